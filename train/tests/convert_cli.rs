//! `train convert` on the `vggt_A` fixture: safetensors → .bpk → safetensors keeps every tensor.

use std::path::PathBuf;
use std::process::Command;

#[path = "../../tests/support/fixtures.rs"]
mod fixtures;

fn fixture() -> PathBuf {
    fixtures::file("vggt_A/weights.safetensors")
}

#[test]
fn convert_round_trips_the_fixture_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let bpk = tmp.path().join("tiny.bpk");
    let back = tmp.path().join("tiny.safetensors");
    let run = |from: &PathBuf, to: &PathBuf| {
        let out = Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["convert", "--preset", "tiny", "--from"])
            .arg(from)
            .arg("--to")
            .arg(to)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    run(&fixture(), &bpk);
    run(&bpk, &back);
    let a = std::fs::read(fixture()).unwrap();
    let b = std::fs::read(&back).unwrap();
    let (sa, sb) =
        (safetensors::SafeTensors::deserialize(&a).unwrap(), safetensors::SafeTensors::deserialize(&b).unwrap());
    let mut names = sa.names();
    names.sort();
    let mut nb = sb.names();
    nb.sort();
    assert_eq!(names, nb);
    for n in names {
        assert_eq!(sa.tensor(n).unwrap().data(), sb.tensor(n).unwrap().data(), "{n}");
    }
    // A wrong preset is refused, naming the file.
    let out = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["convert", "--preset", "vggt_1b", "--from"])
        .arg(fixture())
        .arg("--to")
        .arg(tmp.path().join("x.bpk"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("weights.safetensors"));
    assert!(!tmp.path().join("x.bpk").exists(), "nothing written on failure");
}

#[test]
fn convert_dit_loads_strictly_and_reinitialises_the_patch_embedding_only_when_asked() {
    use burn::backend::Flex;
    let dir = fixtures::file("cosmos_mv_tiny");
    let preset = format!("json:{}", dir.join("config.json").display());
    let tmp = tempfile::tempdir().unwrap();
    let run = |from: &std::path::Path, to: &std::path::Path, extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["convert", "--model", "dit", "--preset", &preset, "--from"])
            .arg(from)
            .arg("--to")
            .arg(to)
            .args(extra)
            .output()
            .unwrap()
    };
    let bpk = tmp.path().join("dit.bpk");
    let o = run(&dir.join("weights.safetensors"), &bpk, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The .bpk loads strictly and holds the fixture's tensors.
    let cfg = models::videogen::model::CosmosMvConfig::from_diffusers_json(&dir.join("config.json"), 3).unwrap();
    let mut m = cfg.init::<Flex>(&Default::default());
    models::import::load_burnpack(&mut m, &bpk).unwrap();
    let bytes = std::fs::read(dir.join("weights.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("view_embed").unwrap();
    let want: Vec<f32> = t.data().chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    assert_eq!(m.view_embed.as_ref().unwrap().val().into_data().to_vec::<f32>().unwrap(), want);
    // A GE-Sim-like file (fewer input channels in the patch embedding).
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(k, v)| (k, v.shape().to_vec(), v.data().to_vec())).collect();
    for (k, s, d) in tensors.iter_mut() {
        if k == "patch_embed.proj.weight" {
            s[1] -= 24;
            d.truncate(s[0] * s[1] * 4);
        }
    }
    let ge = tmp.path().join("ge.safetensors");
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(k, s, d)| {
            (k.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap())
        })
        .collect();
    safetensors::serialize_to_file(views, None, &ge).unwrap();
    let o = run(&ge, &tmp.path().join("ge.bpk"), &[]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("patch_embed.proj.weight"));
    let o = run(&ge, &tmp.path().join("ge.bpk"), &["--reinit-patch-embed"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("re-initialised"), "{err}");
}
