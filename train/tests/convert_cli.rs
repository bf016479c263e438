//! `train convert` on the `vggt_A` fixture: safetensors → .bpk → safetensors keeps every tensor.

use std::path::PathBuf;
use std::process::Command;

fn fixture() -> PathBuf {
    let root = std::env::var_os("R2E_FIXTURES").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures"));
    let p = root.join("vggt_A/weights.safetensors");
    assert!(p.exists(), "{} not found (set R2E_FIXTURES)", p.display());
    p
}

#[test]
fn convert_round_trips_the_fixture_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let bpk = tmp.path().join("tiny.bpk");
    let back = tmp.path().join("tiny.safetensors");
    let run = |from: &PathBuf, to: &PathBuf| {
        let out = Command::new(env!("CARGO_BIN_EXE_train")).args(["convert", "--preset", "tiny", "--from"]).arg(from).arg("--to").arg(to).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    run(&fixture(), &bpk);
    run(&bpk, &back);
    let a = std::fs::read(fixture()).unwrap();
    let b = std::fs::read(&back).unwrap();
    let (sa, sb) = (safetensors::SafeTensors::deserialize(&a).unwrap(), safetensors::SafeTensors::deserialize(&b).unwrap());
    let mut names = sa.names();
    names.sort();
    let mut nb = sb.names();
    nb.sort();
    assert_eq!(names, nb);
    for n in names {
        assert_eq!(sa.tensor(n).unwrap().data(), sb.tensor(n).unwrap().data(), "{n}");
    }
    // A wrong preset is refused, naming the file.
    let out = Command::new(env!("CARGO_BIN_EXE_train")).args(["convert", "--preset", "vggt_1b", "--from"]).arg(fixture()).arg("--to").arg(tmp.path().join("x.bpk")).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("weights.safetensors"));
    assert!(!tmp.path().join("x.bpk").exists(), "nothing written on failure");
}
