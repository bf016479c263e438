//! What two runs of one recipe must share, read from their output folders: the demos'
//! records (identity and per-file checksums) and every file of a tree with its checksum.

use edit::dataset::manifest::DemoRecord;
use std::path::Path;

pub fn records(out: &Path) -> Vec<DemoRecord> {
    let m: serde_json::Value = data::atomic::read_json(&out.join("manifest.json")).unwrap();
    serde_json::from_value(m["demos"].clone()).unwrap()
}

/// What must be equal between two runs of one recipe: each demo's identity and files.
pub fn identity(rs: &[DemoRecord]) -> Vec<(String, usize, u64, String, Vec<(String, String)>)> {
    rs.iter()
        .map(|r| {
            let files = r.files.iter().map(|f| (f.path.clone(), f.sha256.clone())).collect();
            (r.name.clone(), r.pair.index, r.candidate, r.episode_id.clone(), files)
        })
        .collect()
}

/// Every file of a tree with its checksum, relative paths.
pub fn tree(root: &Path) -> Vec<(String, String)> {
    let mut v = vec![];
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                v.push((rel, edit::dataset::manifest::sha256_file(&p).unwrap()));
            }
        }
    }
    v.sort();
    v
}
