//! Parity of the multi-view DiT's input side with every `cosmos_mv_*` fixture: patch embedding
//! (latents + condition mask + resized padding mask), the timestep embedding (temb before the
//! view embedding, and the RMS-normed embedded timestep) and the view embedding, with the
//! fixture's upstream-named weights loaded through burn-store (missing keys are errors; only the
//! blocks and the output head, not built here yet, may be unused). Sizes from config.json and the
//! tensors. Tolerance 1e-5 of each tensor's scale.

use burn::prelude::*;
use models::videogen::embed::{EmbedConfig, KEYS};
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

fn tensor<const D: usize>(path: &std::path::Path, name: &str) -> Tensor<B, D> {
    let (s, v) = read_tensor(path, name);
    let dims: [usize; D] = s.try_into().unwrap_or_else(|s: Vec<usize>| panic!("{name}: rank {}", s.len()));
    Tensor::<B, 1>::from_floats(v.as_slice(), &device()).reshape(dims)
}

fn host<const D: usize>(t: Tensor<B, D>) -> (Vec<usize>, Vec<f32>) {
    (t.dims().to_vec(), t.into_data().to_vec::<f32>().unwrap())
}

#[test]
fn patch_time_and_view_embeddings_match_the_reference() {
    for dir in fixture_dirs("cosmos_mv_") {
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let u = |k: &str| cfg[k].as_u64().unwrap_or_else(|| panic!("config.json: {k}")) as usize;
        let patch: Vec<usize> =
            cfg["patch_size"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        let views = cfg["_call"]["n_view"].as_u64().unwrap() as usize;
        let ec = EmbedConfig {
            in_channels: u("in_channels"),
            hidden: u("num_attention_heads") * u("attention_head_dim"),
            patch: [patch[0], patch[1], patch[2]],
            concat_padding_mask: cfg["concat_padding_mask"].as_bool().unwrap(),
            views: cfg["use_view_embed"].as_bool().unwrap().then_some(views),
        };
        let dev = device();
        let mut emb = ec.init::<B>(&dev);
        models::import::load_safetensors_mapped(
            &mut emb,
            &dir.join("weights.safetensors"),
            "",
            KEYS,
            &["transformer_blocks.", "norm_out.", "proj_out."],
        )
        .unwrap();
        let inp = dir.join("inputs.safetensors");
        let out = dir.join("outputs.safetensors");
        let tokens = emb.patchify(
            &ec,
            tensor(&inp, "hidden_states"),
            tensor(&inp, "condition_mask"),
            ec.concat_padding_mask.then(|| tensor(&inp, "padding_mask")),
        );
        let (gs, g) = host(tokens);
        let (ws, w) = read_tensor(&out, "patch_embed_out");
        let e = rel_max_err("patch_embed_out", &gs, &g, &ws, &w);
        assert!(e < 1e-5, "{}: patch_embed_out {e:.2e}", dir.display());
        let t: Tensor<B, 5> = tensor(&inp, "timestep");
        let n: usize = t.dims().iter().product();
        let (temb, et) = emb.time(t.reshape([n]), ec.hidden);
        for (name, got) in [("temb_no_view", host(temb)), ("embedded_timestep", host(et))] {
            let (ws, w) = read_tensor(&out, name);
            let e = rel_max_err(name, &got.0, &got.1, &ws, &w);
            assert!(e < 1e-5, "{}: {name} {e:.2e}", dir.display());
        }
        if ec.views.is_some() {
            let (ws, w) = read_tensor(&out, "view_emb");
            let (gs, g) = host(emb.view(ws[0]).unwrap());
            let e = rel_max_err("view_emb", &[gs[0], 1, gs[1]], &g, &ws, &w);
            assert!(e < 1e-5, "{}: view_emb {e:.2e}", dir.display());
        }
    }
}
