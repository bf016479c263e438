//! Loading DiT checkpoints: the fixture's upstream-named weights load strictly; a checkpoint whose
//! patch embedding has another input width (GE-Sim's case) is refused strictly, and with
//! `Reinit::PatchEmbed` loads everything else and reports the re-initialised tensor; a file
//! missing a block tensor is refused naming it.

use burn::backend::Flex;
use models::videogen::import::Reinit;
use models::videogen::model::CosmosMvConfig;
use std::collections::HashMap;

fn tiny_from_fixture(dir: &std::path::Path) -> CosmosMvConfig {
    let cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let u = |k: &str| cfg[k].as_u64().unwrap() as usize;
    let hidden = u("num_attention_heads") * u("attention_head_dim");
    CosmosMvConfig {
        embed: models::videogen::embed::EmbedConfig { in_channels: u("in_channels"), hidden, patch: [1, 2, 2], concat_padding_mask: true, views: Some(3) },
        block: models::videogen::dit::BlockConfig { hidden, heads: u("num_attention_heads"), text_dim: u("text_embed_dim"), lora: u("adaln_lora_dim"), mlp_ratio: 4.0, cross_view_every: 3 },
        num_layers: u("num_layers"),
        out_channels: u("out_channels"),
        rope_scale: [1.0, 3.0, 3.0],
    }
}

fn rewrite(src: &std::path::Path, dst: &std::path::Path, edit: impl Fn(&str, Vec<usize>, Vec<u8>) -> Option<(Vec<usize>, Vec<u8>)>) {
    let bytes = std::fs::read(src).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: HashMap<String, (Vec<usize>, Vec<u8>)> = HashMap::new();
    for (name, t) in st.tensors() {
        if let Some(v) = edit(&name, t.shape().to_vec(), t.data().to_vec()) {
            out.insert(name, v);
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = out.iter().map(|(k, (s, d))| (k.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap())).collect();
    safetensors::serialize_to_file(views, None, dst).unwrap();
}

#[test]
fn strict_loading_and_the_patch_embedding_reinit() {
    let dir = r2e2r_tests::fixture_dirs("cosmos_mv_").remove(0);
    let cfg = tiny_from_fixture(&dir);
    let w = dir.join("weights.safetensors");
    let dev = Default::default();
    let mut m = cfg.init::<Flex>(&dev);
    assert!(m.load_checkpoint(&cfg, &w, Reinit::Strict).unwrap().reinitialised.is_empty());
    let tmp = tempfile::tempdir().unwrap();
    // GE-Sim-like: 6 fewer input channels in the patch embedding.
    let ge = tmp.path().join("ge.safetensors");
    rewrite(&w, &ge, |name, s, d| if name == "patch_embed.proj.weight" { Some((vec![s[0], s[1] - 24], d[..s[0] * (s[1] - 24) * 4].to_vec())) } else { Some((s, d)) });
    let mut m2 = cfg.init::<Flex>(&dev);
    let e = m2.load_checkpoint(&cfg, &ge, Reinit::Strict).err().unwrap().to_string();
    assert!(e.contains("patch_embed.proj.weight") && e.contains("Reinit::PatchEmbed"), "{e}");
    let before = m2.patch_embed.proj.weight.val().into_data();
    let rep = m2.load_checkpoint(&cfg, &ge, Reinit::PatchEmbed).unwrap();
    assert_eq!(rep.reinitialised, vec![("patch_embed.proj.weight".to_string(), vec![32, 108])]);
    assert_eq!(m2.patch_embed.proj.weight.val().into_data(), before, "the patch embedding keeps its initialisation");
    // Everything else did load: the blocks equal the strictly loaded model's.
    let a = m.transformer_blocks[2].attn1.to_q.weight.val().into_data();
    let b = m2.transformer_blocks[2].attn1.to_q.weight.val().into_data();
    assert_eq!(a, b);
    // A missing block tensor is an error naming it, whatever the policy.
    let cut = tmp.path().join("cut.safetensors");
    rewrite(&ge, &cut, |name, s, d| (name != "transformer_blocks.1.attn2.to_k.weight").then_some((s, d)));
    let e = cfg.init::<Flex>(&dev).load_checkpoint(&cfg, &cut, Reinit::PatchEmbed).err().unwrap().to_string();
    assert!(e.contains("transformer_blocks.1.attn2.to_k"), "{e}");
}
