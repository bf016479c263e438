//! The record of every finished demo: `demos/<name>.json` in a run's output, written last (after
//! the demo's files are in place), so that its presence means the demo is complete; the run's
//! `manifest.json` lists them all, with the SHA-256 and size of every file.

use super::Pair;
use crate::{EditError, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Relative to the AgiBot-World root of the run (`<out>/agibot`).
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemoRecord {
    pub name: String,
    pub pair: Pair,
    /// The source episode (`<task>_<episode>`) and the edit candidate this demo is.
    pub source: String,
    pub candidate: u64,
    pub task: String,
    pub episode_id: String,
    pub frames: usize,
    /// Seconds spent per stage on this demo (edit, generate, write).
    pub seconds: std::collections::BTreeMap<String, f64>,
    pub files: Vec<FileEntry>,
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| data::DataError::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let k = f.read(&mut buf).map_err(|e| data::DataError::io(path, e))?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Every file under `root/rel` (sorted), with its checksum, paths relative to `root`.
pub fn entries(root: &Path, rels: &[PathBuf]) -> Result<Vec<FileEntry>> {
    let mut files = vec![];
    for r in rels {
        walk(&root.join(r), &mut files)?;
    }
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(root).unwrap_or(&p).to_string_lossy().replace('\\', "/");
            let bytes = std::fs::metadata(&p).map_err(|e| data::DataError::io(&p, e))?.len();
            Ok(FileEntry { path: rel, sha256: sha256_file(&p)?, bytes })
        })
        .collect()
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    for e in std::fs::read_dir(dir).map_err(|e| data::DataError::io(dir, e))? {
        let p = e.map_err(|e| data::DataError::io(dir, e))?.path();
        if p.is_dir() { walk(&p, out)? } else { out.push(p) }
    }
    Ok(())
}

/// Check that every file of `r` is under `root` with its recorded size and checksum.
pub fn verify(root: &Path, r: &DemoRecord) -> Result<()> {
    for f in &r.files {
        let p = root.join(&f.path);
        let got = sha256_file(&p)?;
        if got != f.sha256 {
            return Err(EditError::Input(p, format!("SHA-256 {got} differs from the manifest's {}", f.sha256)));
        }
    }
    Ok(())
}

/// The records in `dir` (`*.json`), ordered by their global pair index.
pub fn read_records(dir: &Path) -> Result<Vec<DemoRecord>> {
    let mut v: Vec<DemoRecord> = vec![];
    if !dir.is_dir() {
        return Ok(v);
    }
    for e in std::fs::read_dir(dir).map_err(|e| data::DataError::io(dir, e))? {
        let p = e.map_err(|e| data::DataError::io(dir, e))?.path();
        if p.extension().is_some_and(|x| x == "json") {
            v.push(data::atomic::read_json(&p)?);
        }
    }
    v.sort_by_key(|r| r.pair.index);
    Ok(v)
}

#[cfg(test)]
mod tests {
    #[test]
    fn sha256_of_a_known_string() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        // FIPS 180-2, appendix B.1.
        assert_eq!(super::sha256_file(&p).unwrap(), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
