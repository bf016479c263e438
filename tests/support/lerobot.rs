//! The real LeRobot clients, shared by every test package that loads what we write
//! (`tests/lib.rs` re-exports it; `edit`'s tests include this file with `#[path]`).

use std::path::{Path, PathBuf};

/// The Python with LeRobot 0.4.x (the v3.0 client): `$R2E_LEROBOT3_PYTHON`, else the venv that
/// `scripts/deps.sh --lerobot` makes. Missing: the test fails, naming how to make it.
pub fn lerobot3_python() -> PathBuf {
    let p = std::env::var_os("R2E_LEROBOT3_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/r2e2r-lerobot3/bin/python")
    });
    assert!(p.exists(), "{} not found: run `bash scripts/deps.sh --lerobot` (or set R2E_LEROBOT3_PYTHON)", p.display());
    p
}

/// The Python with LeRobot 0.3.3 (the v2.1 client): `$R2E_LEROBOT2_PYTHON`, else the venv that
/// `scripts/deps.sh --lerobot` makes.
#[allow(dead_code)]
pub fn lerobot2_python() -> PathBuf {
    let p = std::env::var_os("R2E_LEROBOT2_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/r2e2r-lerobot2/bin/python")
    });
    assert!(p.exists(), "{} not found: run `bash scripts/deps.sh --lerobot` (or set R2E_LEROBOT2_PYTHON)", p.display());
    p
}

/// `lerobot-doctor` beside that Python (installed into the same venv by `deps.sh --lerobot`).
#[allow(dead_code)]
pub fn lerobot_doctor() -> PathBuf {
    let p = lerobot3_python().with_file_name("lerobot-doctor");
    assert!(p.exists(), "{} not found: run `bash scripts/deps.sh --lerobot`", p.display());
    p
}

/// Run a Python script with `python`, `args` after it; its stdout (a failure fails the test).
pub fn run_script(python: &Path, code: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(code)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}
