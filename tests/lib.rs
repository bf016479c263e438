//! Helpers shared by the cross-crate integration tests in `tests/tests/`.

use data::synth::{Flavor, ParamLayout, SynthConfig};
use std::path::{Path, PathBuf};

/// The parity fixtures: `$R2E_FIXTURES`, default `../shared/fixtures` relative to the workspace.
/// A missing folder is a test failure, never a skip.
pub fn fixtures_dir() -> PathBuf {
    let p = std::env::var_os("R2E_FIXTURES").map(PathBuf::from).unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures"));
    assert!(p.is_dir(), "fixture folder {} not found (set R2E_FIXTURES)", p.display());
    p
}

/// A small synthetic config for tests: 60 frames at 128×96.
pub fn small(flavor: Flavor, seed: u64) -> SynthConfig {
    SynthConfig { flavor, episodes: 1, frames: 60, seed, width: 128, height: 96, task_id: 9001, with_cup: false, param_layout: ParamLayout::Beta }
}

/// Generate `cfg` into a fresh temp dir.
pub fn generate(cfg: &SynthConfig) -> (tempfile::TempDir, Vec<String>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = data::synth::generate(dir.path(), cfg, &|_, _| {}).expect("synthetic generation");
    (dir, ids)
}

/// Recursively copy a folder (to corrupt a copy of an episode).
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read_dir") {
        let e = e.expect("entry");
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), to).expect("copy");
        }
    }
}
