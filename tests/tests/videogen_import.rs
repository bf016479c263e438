//! Loading DiT checkpoints: the fixture's upstream-named weights load strictly; a checkpoint whose
//! patch embedding has another input width (GE-Sim's case) is refused strictly, and with
//! `Reinit::PatchEmbed` loads everything else and reports the re-initialised tensor; a file
//! missing a block tensor is refused naming it.

use burn::backend::Flex;
use models::videogen::import::Reinit;
use models::videogen::model::CosmosMvConfig;
use std::collections::HashMap;

fn rewrite(
    src: &std::path::Path,
    dst: &std::path::Path,
    edit: impl Fn(&str, Vec<usize>, Vec<u8>) -> Option<(Vec<usize>, Vec<u8>)>,
) {
    let bytes = std::fs::read(src).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: HashMap<String, (Vec<usize>, Vec<u8>)> = HashMap::new();
    for (name, t) in st.tensors() {
        if let Some(v) = edit(&name, t.shape().to_vec(), t.data().to_vec()) {
            out.insert(name, v);
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = out
        .iter()
        .map(|(k, (s, d))| {
            (k.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap())
        })
        .collect();
    safetensors::serialize_to_file(views, None, dst).unwrap();
}

#[test]
fn strict_loading_and_the_patch_embedding_reinit() {
    // Every `cosmos_mv_*` fixture, every size from its own config.json.
    for dir in r2e2r_tests::fixture_dirs("cosmos_mv_") {
        check_fixture(&dir);
    }
}

fn check_fixture(dir: &std::path::Path) {
    let cfg = CosmosMvConfig::from_diffusers_json(&dir.join("config.json"), 3).unwrap_or_else(|e| panic!("{e}"));
    let w = dir.join("weights.safetensors");
    let dev = Default::default();
    let mut m = cfg.init::<Flex>(&dev);
    assert!(m.load_checkpoint(&cfg, &w, Reinit::Strict).unwrap().reinitialised.is_empty(), "{}", dir.display());
    let tmp = tempfile::tempdir().unwrap();
    // GE-Sim-like: 6 fewer input channels (× the 2×2 patch) in the patch embedding.
    let ge = tmp.path().join("ge.safetensors");
    let cut_cols = 6 * cfg.embed.patch.iter().product::<usize>();
    let bytes = std::fs::read(&w).unwrap();
    let orig = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap()
        .tensor("patch_embed.proj.weight")
        .unwrap()
        .shape()
        .to_vec();
    rewrite(&w, &ge, |name, s, d| {
        if name == "patch_embed.proj.weight" {
            Some((vec![s[0], s[1] - cut_cols], d[..s[0] * (s[1] - cut_cols) * 4].to_vec()))
        } else {
            Some((s, d))
        }
    });
    let mut m2 = cfg.init::<Flex>(&dev);
    let e = m2.load_checkpoint(&cfg, &ge, Reinit::Strict).err().unwrap().to_string();
    assert!(e.contains("patch_embed.proj.weight") && e.contains("Reinit::PatchEmbed"), "{e}");
    let before = m2.patch_embed.proj.weight.val().into_data();
    let rep = m2.load_checkpoint(&cfg, &ge, Reinit::PatchEmbed).unwrap();
    assert_eq!(rep.reinitialised, vec![("patch_embed.proj.weight".to_string(), vec![orig[0], orig[1] - cut_cols])]);
    assert_eq!(m2.patch_embed.proj.weight.val().into_data(), before, "the patch embedding keeps its initialisation");
    // Everything else did load: every block equals the strictly loaded model's.
    for (a, b) in m.transformer_blocks.iter().zip(&m2.transformer_blocks) {
        assert_eq!(a.attn1.to_q.weight.val().into_data(), b.attn1.to_q.weight.val().into_data());
        assert_eq!(a.ff.proj_out.weight.val().into_data(), b.ff.proj_out.weight.val().into_data());
    }
    // A missing block tensor is an error naming it, whatever the policy.
    let last = format!("transformer_blocks.{}.attn2.to_k.weight", cfg.num_layers - 1);
    let cut = tmp.path().join("cut.safetensors");
    rewrite(&ge, &cut, |name, s, d| (name != last).then_some((s, d)));
    let e = cfg.init::<Flex>(&dev).load_checkpoint(&cfg, &cut, Reinit::PatchEmbed).err().unwrap().to_string();
    assert!(e.contains(last.trim_end_matches(".weight")), "{e}");
}
