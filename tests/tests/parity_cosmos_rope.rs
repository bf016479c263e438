//! Parity of the Cosmos 3-D RoPE tables with every `cosmos_mv_*` fixture (`rope_cos`,
//! `rope_sin`), sizes from its config.json (head dim, `rope_scale`, patch size) and tensors (the
//! latent grid of `patch_embed_out`, `fps`). Tolerance 1e-6 (f32 cos/sin of small angles).

use r2e2r_tests::{fixture_dirs, read_tensor, rel_max_err};

#[test]
fn rope_tables_match_the_reference() {
    for dir in fixture_dirs("cosmos_mv_") {
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let head_dim = cfg["attention_head_dim"].as_u64().unwrap() as usize;
        let scale: Vec<f64> = cfg["rope_scale"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let out = dir.join("outputs.safetensors");
        let (pe, _) = read_tensor(&out, "patch_embed_out");
        let (t, h, w) = (pe[1], pe[2], pe[3]);
        let (_, fps) = read_tensor(&dir.join("inputs.safetensors"), "fps");
        let (cos, sin) =
            models::videogen::rope::tables(head_dim, t, h, w, Some(fps[0] as f64), [scale[0], scale[1], scale[2]]);
        let (cs, want_c) = read_tensor(&out, "rope_cos");
        let (ss, want_s) = read_tensor(&out, "rope_sin");
        let shape = vec![t * h * w, head_dim];
        let ec = rel_max_err("rope_cos", &shape, &cos, &cs, &want_c);
        let es = rel_max_err("rope_sin", &shape, &sin, &ss, &want_s);
        assert!(ec < 1e-6 && es < 1e-6, "{}: cos {ec:.2e} sin {es:.2e}", dir.display());
    }
}
