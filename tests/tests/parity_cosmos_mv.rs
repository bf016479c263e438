//! Stage-by-stage parity of the whole multi-view DiT forward with every `cosmos_mv_*` fixture:
//! patch embedding, every block's self-attention output, cross-attention output and block output
//! (cross-view attention in blocks divisible by 3), `norm_out`, `proj_out` and the final sample,
//! with all of the fixture's upstream-named weights loaded (missing or unused keys are errors).
//! Sizes from config.json (heads, head dim, layers, text dim, LoRA dim, MLP ratio, patch,
//! rope_scale, views) and the tensors. Tolerance 1e-4 of each tensor's scale (f32, four blocks).

use burn::prelude::*;
use models::videogen::dit::BlockConfig;
use models::videogen::embed::EmbedConfig;
use models::videogen::model::{CosmosMvConfig, keys};
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

fn tensor<const D: usize>(path: &std::path::Path, name: &str) -> Tensor<B, D> {
    let (s, v) = read_tensor(path, name);
    let dims: [usize; D] = s.try_into().unwrap_or_else(|s: Vec<usize>| panic!("{name}: rank {}", s.len()));
    Tensor::<B, 1>::from_floats(v.as_slice(), &device()).reshape(dims)
}

fn check<const D: usize>(dir: &std::path::Path, name: &str, t: Tensor<B, D>, tol: f64) -> f64 {
    let (gs, g) = (t.dims().to_vec(), t.into_data().to_vec::<f32>().unwrap());
    let (ws, w) = read_tensor(&dir.join("outputs.safetensors"), name);
    let e = rel_max_err(name, &gs, &g, &ws, &w);
    assert!(e < tol, "{}: {name} {e:.2e}", dir.display());
    e
}

#[test]
fn multiview_dit_forward_matches_the_reference_stage_by_stage() {
    for dir in fixture_dirs("cosmos_mv_") {
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let u = |k: &str| cfg[k].as_u64().unwrap_or_else(|| panic!("config.json: {k}")) as usize;
        let arr = |k: &str| -> Vec<f64> {
            cfg[k]
                .as_array()
                .unwrap_or_else(|| panic!("config.json: {k}"))
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        let patch = arr("patch_size");
        let rs = arr("rope_scale");
        let views = cfg["_call"]["n_view"].as_u64().unwrap() as usize;
        let hidden = u("num_attention_heads") * u("attention_head_dim");
        let mc = CosmosMvConfig {
            embed: EmbedConfig {
                in_channels: u("in_channels"),
                hidden,
                patch: [patch[0] as usize, patch[1] as usize, patch[2] as usize],
                concat_padding_mask: cfg["concat_padding_mask"].as_bool().unwrap(),
                views: cfg["use_view_embed"].as_bool().unwrap().then_some(views),
            },
            block: BlockConfig {
                hidden,
                heads: u("num_attention_heads"),
                text_dim: u("text_embed_dim"),
                lora: u("adaln_lora_dim"),
                mlp_ratio: cfg["mlp_ratio"].as_f64().unwrap(),
                cross_view_every: 3,
            },
            num_layers: u("num_layers"),
            out_channels: u("out_channels"),
            rope_scale: [rs[0], rs[1], rs[2]],
        };
        let dev = device();
        let mut m = mc.init::<B>(&dev);
        models::import::load_safetensors_mapped(&mut m, &dir.join("weights.safetensors"), "", &keys(), &[]).unwrap();
        let inp = dir.join("inputs.safetensors");
        let t: Tensor<B, 5> = tensor(&inp, "timestep");
        let [bv, _, nt, _, _] = t.dims();
        let (_, fps) = read_tensor(&inp, "fps");
        let (out, tr) = m.forward(
            &mc,
            tensor(&inp, "hidden_states"),
            tensor(&inp, "condition_mask"),
            t.reshape([bv, nt]),
            tensor(&inp, "encoder_hidden_states"),
            mc.embed.concat_padding_mask.then(|| tensor(&inp, "padding_mask")),
            views,
            Some(fps[0] as f64),
        );
        let mut worst = check(&dir, "patch_embed_out", tr.patch_tokens, 1e-5);
        for (i, (taps, h)) in tr.blocks.into_iter().enumerate() {
            worst = worst.max(check(&dir, &format!("block{i}_attn1_out"), taps.attn1, 1e-4));
            worst = worst.max(check(&dir, &format!("block{i}_attn2_out"), taps.attn2, 1e-4));
            worst = worst.max(check(&dir, &format!("block{i}_out"), h, 1e-4));
        }
        worst = worst.max(check(&dir, "norm_out_out", tr.norm_out, 1e-4));
        worst = worst.max(check(&dir, "proj_out_out", tr.proj_out, 1e-4));
        worst = worst.max(check(&dir, "sample", out, 1e-4));
        eprintln!("{}: worst relative error over the stages {worst:.2e}", dir.display());
        // The view grouping is tested: attending across views in block 1 too (every block)
        // misses the reference's intra-view block 1.
        let within = CosmosMvConfig { block: BlockConfig { cross_view_every: 1, ..mc.block.clone() }, ..mc.clone() };
        let t: Tensor<B, 5> = tensor(&inp, "timestep");
        let (_, tr) = m.forward(
            &within,
            tensor(&inp, "hidden_states"),
            tensor(&inp, "condition_mask"),
            t.reshape([bv, nt]),
            tensor(&inp, "encoder_hidden_states"),
            mc.embed.concat_padding_mask.then(|| tensor(&inp, "padding_mask")),
            views,
            Some(fps[0] as f64),
        );
        let (ws, w) = read_tensor(&dir.join("outputs.safetensors"), "block1_attn1_out");
        let got = tr.blocks.into_iter().nth(1).unwrap().0.attn1;
        let e = rel_max_err("block1 across views", &got.dims(), &got.into_data().to_vec::<f32>().unwrap(), &ws, &w);
        assert!(e > 1e-2, "cross-view attention in block 1 should differ from the reference, got {e:.2e}");
    }
}
