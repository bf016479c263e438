//! HDF5 interoperability with h5py (the authors' loaders use h5py): a file h5py writes the way
//! the release does (chunked, gzip + shuffle, float64 + empty float32 + int64) reads through
//! our reader, and h5py reads ours with the release's dtypes and shapes. `R2E_PYTHON` names a
//! Python with h5py (`scripts/deps.sh` makes one); without it this test fails.

use data::proprio::ProprioStats;
use r2e2r_tests::run_py;

const WRITE: &str = r#"
import h5py, numpy as np, sys
n = 37
rng = np.random.default_rng(0)
with h5py.File(sys.argv[1] if len(sys.argv) > 1 else "__PATH__", "w") as f:
    def d(name, a):
        f.create_dataset(name, data=a, chunks=True if a.size else None, compression="gzip" if a.size else None, shuffle=bool(a.size))
    d("timestamp", (1740109484562531000 + np.arange(n) * 33333333).astype(np.int64))
    d("state/joint/position", rng.normal(size=(n, 14)))
    d("state/joint/current_value", np.round(rng.normal(size=(n, 14)) * 1000))
    d("state/effector/position", rng.uniform(0, 120, size=(n, 2)))
    d("state/end/position", rng.normal(size=(n, 2, 3)))
    q = rng.normal(size=(n, 2, 4)); q /= np.linalg.norm(q, axis=-1, keepdims=True)
    d("state/end/orientation", q)
    d("state/head/position", rng.normal(size=(n, 2)))
    d("state/waist/position", rng.normal(size=(n, 2)))
    for e in ["state/robot/position", "state/robot/orientation", "state/joint/effort", "state/end/wrench", "action/robot/position"]:
        d(e, np.zeros((0,), np.float32))
    m = np.array([1, 5, 9], np.int64)
    d("action/joint/position", rng.normal(size=(3, 14))); d("action/joint/index", m)
    d("action/effector/position", rng.uniform(0, 1, size=(n, 2))); d("action/effector/index", np.arange(n, dtype=np.int64))
    d("action/end/position", rng.normal(size=(3, 2, 3))); d("action/end/orientation", q[:3]); d("action/end/index", np.zeros((0,), np.int64))
    d("action/head/position", rng.normal(size=(n, 2))); d("action/head/index", np.arange(n, dtype=np.int64))
    d("action/waist/position", rng.normal(size=(n, 2))); d("action/waist/index", np.arange(n, dtype=np.int64))
    d("action/robot/velocity", rng.normal(size=(n, 2))); d("action/robot/index", np.arange(n, dtype=np.int64))
    print(repr(float(f["state/joint/position"][7, 3])), repr(float(f["action/joint/position"][1, 13])))
"#;

#[test]
fn h5py_files_read_here_and_ours_read_in_h5py() {
    let dir = tempfile::tempdir().unwrap();
    let theirs = dir.path().join("theirs.h5");
    let printed = run_py(&WRITE.replace("__PATH__", theirs.to_str().unwrap()));
    let want: Vec<f64> = printed.split_whitespace().map(|s| s.parse().unwrap()).collect();
    let p = ProprioStats::read(&theirs).expect("h5py-written chunked+gzip file reads");
    assert_eq!(p.len(), 37);
    assert_eq!(p.joint_position.row(7)[3], want[0]);
    let j = p.action_joint_full(&theirs).unwrap();
    assert_eq!(j.row(5)[13], want[1], "sparse action scattered to its index");
    let e = p.action_end_position_full(&theirs).unwrap();
    assert_eq!(e.row(0), p.end_position.row(0), "end index empty: falls back on the joint index");
    assert_ne!(e.row(1), p.end_position.row(1));

    let ours = dir.path().join("ours.h5");
    p.write(&ours).unwrap();
    let out = run_py(&format!(
        "import h5py\nf = h5py.File({:?}, 'r')\nprint(f['state/end/orientation'].dtype, f['state/end/orientation'].shape, f['state/robot/position'].dtype, f['state/robot/position'].shape, f['timestamp'].dtype, repr(float(f['state/joint/position'][7, 3])))",
        ours.to_str().unwrap()
    ));
    assert_eq!(out.trim(), format!("float64 (37, 2, 4) float32 (0,) int64 {:?}", want[0]));
}
