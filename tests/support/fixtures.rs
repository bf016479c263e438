//! The parity-fixture root, the one lookup every test package shares (`tests/lib.rs` and the
//! integration tests of `edit` and `train` include this file with `#[path]`): `$R2E_FIXTURES`,
//! default `../shared/fixtures` beside the workspace. A missing folder or file fails the test.

use std::path::{Path, PathBuf};

/// The fixture folder (must exist).
pub fn root() -> PathBuf {
    let p = std::env::var_os("R2E_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures"));
    assert!(p.is_dir(), "fixture folder {} not found (set R2E_FIXTURES)", p.display());
    p
}

/// `rel` under the fixture folder (must exist), e.g. `vggt_A/weights.safetensors`.
#[allow(dead_code)]
pub fn file(rel: &str) -> PathBuf {
    let p = root().join(rel);
    assert!(p.exists(), "{} not found (set R2E_FIXTURES)", p.display());
    p
}
