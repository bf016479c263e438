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
    if let Some(p) = path.parent()
        && !p.as_os_str().is_empty()
    {
        std::fs::create_dir_all(p).map_err(|e| DataError::io(p, e))?;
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

/// A result folder assembled under `<out>/.staging/<key>/` and moved into place by `commit`.
/// Dropped uncommitted (an error, a rejected result) its staging folder is removed; either way
/// `<out>/.staging` is removed once empty, so after a run no output folder holds it (the
/// authors' scripts parse every entry of an output folder as a demo or a task).
pub struct Staged {
    out: PathBuf,
    path: PathBuf,
}

impl Staged {
    /// A fresh (emptied, created) `<out>/.staging/<key>/`.
    pub fn new(out: &Path, key: &str) -> Result<Staged> {
        let path = out.join(".staging").join(key);
        if path.exists() {
            std::fs::remove_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
        }
        std::fs::create_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
        Ok(Staged { out: out.into(), path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Move the folder to `dest`; an existing `dest` is an error unless `replace`.
    pub fn commit(self, dest: &Path, replace: bool) -> Result<PathBuf> {
        self.move_tree(Path::new(""), dest, replace)?;
        Ok(dest.into())
    }

    /// Move each sub-tree `<stage>/<rel>` to `<root>/<rel>` (replacing a stale one).
    pub fn commit_trees(self, root: &Path, rels: &[PathBuf]) -> Result<()> {
        for r in rels {
            self.move_tree(r, &root.join(r), true)?;
        }
        Ok(())
    }

    fn move_tree(&self, rel: &Path, dest: &Path, replace: bool) -> Result<()> {
        if dest.exists() {
            if !replace {
                return Err(DataError::invalid(dest, "already exists"));
            }
            std::fs::remove_dir_all(dest).map_err(|e| DataError::io(dest, e))?;
        }
        ensure_parent(dest)?;
        std::fs::rename(self.path.join(rel), dest).map_err(|e| DataError::io(dest, e))
    }
}

impl Drop for Staged {
    /// After a commit only empty leftovers remain; uncommitted, the half result goes too.
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
        let _ = std::fs::remove_dir(self.out.join(".staging"));
    }
}

/// Bytes of every file under `dir` (0 for a missing folder).
pub fn tree_bytes(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else { return 0 };
    rd.flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => tree_bytes(&e.path()),
            _ => e.metadata().map(|m| m.len()).unwrap_or(0),
        })
        .sum()
}
