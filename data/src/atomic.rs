//! Write-then-rename helpers, so that an interrupted or failed job never leaves a half-written
//! file (or episode folder) under its final name.

use crate::error::{DataError, Result};
use std::path::{Path, PathBuf};

/// The temporary name used while `path` is being written: same folder, so `rename` is atomic.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Create the parent folder of `path`.
pub fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(p) = path.parent() {
        if !p.as_os_str().is_empty() {
            std::fs::create_dir_all(p).map_err(|e| DataError::io(p, e))?;
        }
    }
    Ok(())
}

/// Write `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_with(path, |tmp| std::fs::write(tmp, bytes).map_err(|e| DataError::io(tmp, e)))
}

/// Run `f` on a temporary path and rename the result to `path` only if `f` succeeded.
pub fn write_with(path: &Path, f: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    ensure_parent(path)?;
    let tmp = temp_path(path);
    match f(&tmp) {
        Ok(()) => std::fs::rename(&tmp, path).map_err(|e| DataError::io(path, e)),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Serialize `value` as pretty JSON to `path` atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let s = serde_json::to_vec_pretty(value).map_err(|e| DataError::Json { path: path.into(), source: e })?;
    write_bytes(path, &s)
}

/// Read and parse a JSON file; errors name the file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| DataError::Json { path: path.into(), source: e })
}

/// Build a whole folder under a temporary sibling name and rename it into place when `f`
/// succeeds; on failure the temporary folder is removed. An existing `dir` is replaced.
pub fn build_dir(dir: &Path, f: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    ensure_parent(dir)?;
    let tmp = temp_path(dir);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| DataError::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| DataError::io(&tmp, e))?;
    match f(&tmp) {
        Ok(()) => {
            if dir.exists() {
                std::fs::remove_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
            }
            std::fs::rename(&tmp, dir).map_err(|e| DataError::io(dir, e))
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}
