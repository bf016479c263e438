//! Helpers shared by the cross-crate integration tests in `tests/tests/`.

use data::synth::{Flavor, ParamLayout, SynthConfig};
use std::path::{Path, PathBuf};

#[path = "support/fixtures.rs"]
mod fixtures;
#[path = "support/lerobot.rs"]
mod lerobot;
pub use lerobot::{lerobot_doctor, lerobot3_python, run_script};

/// The backend of the fixture parity tests: the one `models::backend` picks from this crate's
/// features (flex by default; `--features wgpu|cuda|tch` run the same tests there).
pub type B = models::backend::Inner;

/// The device of the parity tests: `models::backend::device` (wgpu: the best adapter, lavapipe
/// on a CPU; cuda: GPU 0; tch: GPU 0 if libtorch sees one; `R2E_DEVICE` overrides).
/// `R2E_EXPECT_BACKEND` (set by `scripts/wgpu_parity.sh` and `scripts/gpu_check.sh`) must name
/// the backend these tests were built for, so a feature mix-up cannot pass on flex unseen.
pub fn device() -> burn::tensor::Device<B> {
    if let Ok(want) = std::env::var("R2E_EXPECT_BACKEND") {
        assert_eq!(BACKEND, want, "R2E_EXPECT_BACKEND={want}, but these tests were built for {BACKEND}");
    }
    models::backend::device::<B>()
}

/// The name of [`B`], for messages.
pub const BACKEND: &str = models::backend::NAME;

/// The parity fixtures: `$R2E_FIXTURES`, default `../shared/fixtures` beside the workspace.
/// A missing folder is a test failure, never a skip.
pub fn fixtures_dir() -> PathBuf {
    fixtures::root()
}

/// The key-list specs (`vggt-1b-keys.txt`, `videogen-dit-keys.txt`): `R2E_SPECS`, default
/// `../shared/specs` (never read through the fixture root).
pub fn specs_dir() -> PathBuf {
    let p = std::env::var_os("R2E_SPECS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/specs"));
    assert!(p.is_dir(), "specs folder {} not found (set R2E_SPECS)", p.display());
    p
}

/// The `vggt_*` fixtures that carry `loss.safetensors` (forward-only ones do not); none is an
/// error, not a skip.
pub fn loss_fixture_dirs() -> Vec<PathBuf> {
    let v: Vec<PathBuf> = fixture_dirs("vggt_").into_iter().filter(|d| d.join("loss.safetensors").is_file()).collect();
    assert!(!v.is_empty(), "no vggt_* fixture under {} has loss.safetensors", fixtures_dir().display());
    v
}

/// A small synthetic config for tests: 60 frames at 128×96.
pub fn small(flavor: Flavor, seed: u64) -> SynthConfig {
    SynthConfig {
        flavor,
        episodes: 1,
        frames: 60,
        seed,
        width: 128,
        height: 96,
        task_id: 9001,
        with_cup: false,
        param_layout: ParamLayout::Beta,
        scene_seed: None,
    }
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

/// Every fixture folder whose name starts with `prefix` (at least one, or the test fails).
pub fn fixture_dirs(prefix: &str) -> Vec<PathBuf> {
    let root = fixtures_dir();
    let mut v: Vec<PathBuf> = std::fs::read_dir(&root)
        .expect("fixture root")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix) && e.path().is_dir())
        .map(|e| e.path())
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no `{prefix}*` fixture under {}", root.display());
    v
}

/// A float32 tensor from a safetensors file: (shape, values).
pub fn read_tensor(path: &Path, name: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{}: tensor `{name}`: {e}", path.display()));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{}: `{name}` is not f32", path.display());
    (t.shape().to_vec(), t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

/// max |got − want| / max |want|; each value list must fill its shape, and the shapes agree.
pub fn rel_max_err(stage: &str, got_shape: &[usize], got: &[f32], want_shape: &[usize], want: &[f32]) -> f64 {
    // The values must fill their shapes: a too-short output cannot pass by zipping short.
    assert_eq!(
        got.len(),
        got_shape.iter().product::<usize>(),
        "{stage}: {} computed values for shape {got_shape:?}",
        got.len()
    );
    assert_eq!(
        want.len(),
        want_shape.iter().product::<usize>(),
        "{stage}: {} expected values for shape {want_shape:?}",
        want.len()
    );
    assert_eq!(got_shape, want_shape, "{stage}: shape");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs() as f64)).max(1e-12);
    got.iter().zip(want).fold(0.0f64, |m, (a, b)| m.max((*a as f64 - *b as f64).abs())) / scale
}

/// A bool tensor from a safetensors file: (shape, values).
pub fn read_bool(path: &Path, name: &str) -> (Vec<usize>, Vec<bool>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{}: tensor `{name}`: {e}", path.display()));
    assert_eq!(t.dtype(), safetensors::Dtype::BOOL, "{}: `{name}` is not bool", path.display());
    (t.shape().to_vec(), t.data().iter().map(|&b| b != 0).collect())
}

/// A float64 scalar from a safetensors file.
pub fn read_f64_scalar(path: &Path, name: &str) -> f64 {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{}: tensor `{name}`: {e}", path.display()));
    assert_eq!(
        (t.dtype(), t.data().len()),
        (safetensors::Dtype::F64, 8),
        "{}: `{name}` is not an f64 scalar",
        path.display()
    );
    f64::from_le_bytes(t.data().try_into().expect("8 bytes"))
}

/// The Python of the interoperability tests (h5py, NumPy): `$R2E_PYTHON`, else the venv that
/// `scripts/deps.sh` makes, else `python3`.
pub fn python() -> String {
    std::env::var("R2E_PYTHON").unwrap_or_else(|_| {
        let venv = PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cache/r2e2r-py/bin/python");
        if venv.exists() { venv.display().to_string() } else { "python3".into() }
    })
}

/// Run a Python snippet; its stdout. A failure (no Python, a missing module, an exception)
/// fails the test with Python's stderr.
pub fn run_py(code: &str) -> String {
    let out =
        std::process::Command::new(python()).arg("-c").arg(code).output().unwrap_or_else(|e| {
            panic!("cannot run {} (set R2E_PYTHON to a Python with h5py and numpy): {e}", python())
        });
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}
