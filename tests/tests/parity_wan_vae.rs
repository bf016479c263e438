//! Parity of the Wan 2.1 VAE with every `wan_vae_*` fixture (upstream-named weights, missing or
//! unused keys are errors): posterior moments of a clip and of a single frame, the clamped
//! logvar, the normalised mean (and back), the non-tiled decode, and tiled encode/decode with the
//! fixture's tiling (and their untiled twins). Sizes from config.json and the tensors. Tolerance 1e-4 of scale.

use burn::prelude::*;
use models::vae::{KEYS, WanVaeConfig};
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

fn tensor(path: &std::path::Path, name: &str) -> Tensor<B, 5> {
    let (s, v) = read_tensor(path, name);
    Tensor::<B, 1>::from_floats(v.as_slice(), &device()).reshape([s[0], s[1], s[2], s[3], s[4]])
}

fn check(dir: &std::path::Path, name: &str, t: Tensor<B, 5>) {
    let (gs, g) = (t.dims().to_vec(), t.into_data().to_vec::<f32>().unwrap());
    let (ws, w) = read_tensor(&dir.join("outputs.safetensors"), name);
    let e = rel_max_err(name, &gs, &g, &ws, &w);
    assert!(e < 1e-4, "{}: {name} {e:.2e}", dir.display());
}

#[test]
fn wan_vae_encode_and_decode_match_the_reference() {
    for dir in fixture_dirs("wan_vae_") {
        let c: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let us =
            |k: &str| -> Vec<usize> { c[k].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect() };
        let fs =
            |k: &str| -> Vec<f32> { c[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect() };
        let cfg = WanVaeConfig {
            base_dim: c["base_dim"].as_u64().unwrap() as usize,
            z_dim: c["z_dim"].as_u64().unwrap() as usize,
            dim_mult: us("dim_mult"),
            num_res_blocks: c["num_res_blocks"].as_u64().unwrap() as usize,
            temperal_downsample: c["temperal_downsample"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_bool().unwrap())
                .collect(),
            latents_mean: fs("latents_mean"),
            latents_std: fs("latents_std"),
        };
        let mut vae = cfg.init::<B>(&device());
        models::import::load_safetensors_mapped(&mut vae, &dir.join("weights.safetensors"), "", KEYS, &[]).unwrap();
        let inp = dir.join("inputs.safetensors");
        check(&dir, "video_moments", vae.encode_moments(tensor(&inp, "video")));
        check(&dir, "image_moments", vae.encode_moments(tensor(&inp, "image")));
        let (mean, logvar) = vae.encode(tensor(&inp, "video"));
        check(&dir, "video_logvar", logvar);
        check(&dir, "video_mean_normalized", vae.normalize(&cfg, mean.clone()));
        let back = vae.denormalize(&cfg, vae.normalize(&cfg, mean.clone()));
        check(&dir, "video_mean", back);
        check(&dir, "decoded", vae.decode(tensor(&inp, "z")));
        // Tiled paths with the fixture's tiling (sample tile/stride), and their untiled twins.
        let t = &c["_tiling_for_*48"];
        let tiling = models::vae::Tiling {
            tile: t["tile_sample_min_height"].as_u64().unwrap() as usize,
            stride: t["tile_sample_stride_height"].as_u64().unwrap() as usize,
        };
        check(&dir, "tiled_video48_moments", vae.encode_moments_tiled(tensor(&inp, "video48"), tiling));
        check(&dir, "tiled_decoded48", vae.decode_tiled(tensor(&inp, "z48"), tiling));
        check(&dir, "untiled_video48_moments", vae.encode_moments(tensor(&inp, "video48")));
        check(&dir, "untiled_decoded48", vae.decode(tensor(&inp, "z48")));
    }
}
