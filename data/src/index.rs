//! Episode index of an AgiBot-World raw-release root: scanned once (in parallel, validating every
//! episode), then cached as JSON so that a dataset of thousands of episodes opens fast. Bad
//! episodes are kept in the index with the reason, and skipped by `episodes()`.

use crate::agibot::RawEpisode;
use crate::error::{DataError, Result};
use crate::task_info::ActionSegment;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const INDEX_VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexEntry {
    pub task_id: String,
    pub episode_id: String,
    pub n_frames: usize,
    pub has_depth: bool,
    /// 2 for grippers, 12 for dexterous hands.
    pub effector_dim: usize,
    pub task_name: String,
    pub segments: Vec<ActionSegment>,
    /// `None` when the episode validated; otherwise why it is skipped.
    pub error: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DatasetIndex {
    pub version: u32,
    /// Relative proprio paths with their sizes: the cache is rebuilt when this changes.
    pub fingerprint: Vec<(String, u64)>,
    pub entries: Vec<IndexEntry>,
}

fn fingerprint(root: &Path) -> Result<Vec<(String, u64)>> {
    let base = root.join("proprio_stats");
    let mut out = vec![];
    let read = |p: &Path| std::fs::read_dir(p).map_err(|e| DataError::io(p, e));
    for t in read(&base)? {
        let t = t.map_err(|e| DataError::io(&base, e))?;
        if !t.path().is_dir() {
            continue;
        }
        for e in read(&t.path())? {
            let e = e.map_err(|e| DataError::io(t.path(), e))?;
            let h5 = e.path().join("proprio_stats.h5");
            if let Ok(m) = std::fs::metadata(&h5) {
                out.push((format!("{}/{}", t.file_name().to_string_lossy(), e.file_name().to_string_lossy()), m.len()));
            }
        }
    }
    out.sort();
    Ok(out)
}

impl DatasetIndex {
    /// Default cache location: `<root>/.r2e2r_index.json`.
    pub fn default_cache(root: &Path) -> PathBuf {
        root.join(".r2e2r_index.json")
    }

    /// Scan every episode (no cache).
    pub fn scan(root: &Path) -> Result<DatasetIndex> {
        let fp = fingerprint(root)?;
        let entries = fp
            .par_iter()
            .map(|(rel, _)| {
                let (task, ep) = rel.split_once('/').expect("task/episode");
                match RawEpisode::open(root, task, ep) {
                    Ok(e) => IndexEntry {
                        task_id: task.into(),
                        episode_id: ep.into(),
                        n_frames: e.n_frames,
                        has_depth: e.has_depth,
                        effector_dim: e.proprio.effector_position.row_len(),
                        task_name: e.task.task_name.clone(),
                        segments: e.task.label_info.action_config.clone(),
                        error: None,
                    },
                    Err(err) => IndexEntry {
                        task_id: task.into(),
                        episode_id: ep.into(),
                        n_frames: 0,
                        has_depth: false,
                        effector_dim: 0,
                        task_name: String::new(),
                        segments: vec![],
                        error: Some(err.to_string()),
                    },
                }
            })
            .collect();
        Ok(DatasetIndex { version: INDEX_VERSION, fingerprint: fp, entries })
    }

    /// Load the cached index if it is current, else scan and write the cache (atomically; a
    /// read-only root simply is not cached).
    pub fn open(root: &Path, cache: Option<&Path>) -> Result<DatasetIndex> {
        let cache = cache.map(Path::to_path_buf).unwrap_or_else(|| Self::default_cache(root));
        if cache.exists()
            && let Ok(idx) = crate::atomic::read_json::<DatasetIndex>(&cache)
            && idx.version == INDEX_VERSION
            && idx.fingerprint == fingerprint(root)?
        {
            return Ok(idx);
        }
        let idx = Self::scan(root)?;
        if let Err(e) = crate::atomic::write_json(&cache, &idx) {
            tracing::warn!("could not cache the episode index: {e}");
        }
        Ok(idx)
    }

    /// Valid episodes (optionally gripper tasks only).
    pub fn episodes(&self) -> impl Iterator<Item = &IndexEntry> {
        self.entries.iter().filter(|e| e.error.is_none())
    }

    /// Episodes of shard `k` of `n` (round-robin by episode, in index order).
    pub fn shard(&self, k: usize, n: usize) -> Vec<&IndexEntry> {
        assert!(n > 0 && k < n, "shard {k} of {n}");
        self.episodes().enumerate().filter(|(i, _)| i % n == k).map(|(_, e)| e).collect()
    }

    pub fn total_frames(&self) -> usize {
        self.episodes().map(|e| e.n_frames).sum()
    }
}
