//! The whole VGGT in bf16 against every `vggt_*` fixture (upstream's f32 outputs): weights and
//! activations in bf16, as `infer recon --bf16` runs it. On Flex this exercises every bf16 path
//! of `nn::host` (the AVX-512 BF16 linear, attention and convolution where the CPU has them,
//! the f32 kernels on converted copies for the rest). Its own test binary: the default dtype
//! is per process.
//!
//! Tolerance: max abs error ≤ 4e-2 of the reference's max abs for depth and points, 6e-2 for
//! the confidences (exp-activated) and the pose; bf16 keeps 8 bits of mantissa (2⁻⁹ relative
//! per rounding), and the error grows through the blocks and heads (measured on `vggt_A`,
//! 2026-12-24: depth 1.4e-2, points 2.2e-2, confidences ≤ 1.9e-2, pose 5.3e-3).

use burn::prelude::*;
use burn::tensor::{DType, FloatDType, IntDType};
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

fn check<const D: usize>(stage: &str, got: Tensor<B, D>, file: &std::path::Path, name: &str, tol: f64) {
    assert_eq!(got.dtype(), DType::BF16, "{stage}: the model ran in {:?}", got.dtype());
    let (ws, wv) = read_tensor(file, name);
    let gs = got.dims().to_vec();
    let gv: Vec<f32> = got.cast(FloatDType::F32).into_data().to_vec().unwrap();
    assert!(gv.iter().all(|v| v.is_finite()), "{stage}: non-finite values in bf16");
    let e = rel_max_err(stage, &gs, &gv, &ws, &wv);
    println!("{stage} (bf16): relative max error {e:.2e}");
    assert!(e <= tol, "{stage} (bf16): relative max error {e:.2e} > {tol:.0e}");
}

#[test]
fn whole_model_in_bf16_matches_every_vggt_fixture_within_bf16_tolerance() {
    let dev = device();
    assert!(
        <B as Backend>::supports_dtype(&dev, DType::BF16),
        "backend `{}` has no bf16: this test needs one that has",
        models::backend::NAME
    );
    burn::tensor::set_default_dtypes::<B>(&dev, FloatDType::BF16, IntDType::I32).expect("bf16 default");
    for dir in fixture_dirs("vggt_") {
        let cfg =
            models::vggt::VggtConfig::from_reference_file(&dir.join("config.json")).unwrap_or_else(|e| panic!("{e}"));
        let mut m = cfg.init::<B>(&dev);
        m.load_safetensors(&dir.join("weights.safetensors")).expect("the checkpoint loads");
        // Checkpoints keep their own dtype on load (f32 here), as in `infer recon --bf16`.
        let m = m.cast(FloatDType::BF16);
        let (shape, img) = read_tensor(&dir.join("inputs.safetensors"), "images");
        let b5: [usize; 5] = match shape.len() {
            4 => [1, shape[0], shape[1], shape[2], shape[3]],
            5 => [shape[0], shape[1], shape[2], shape[3], shape[4]],
            n => panic!("{}: `images` has rank {n}", dir.display()),
        };
        let x = Tensor::<B, 1>::from_floats(img.as_slice(), &dev).reshape(b5);
        let out = m.forward(x);
        let o = dir.join("outputs.safetensors");
        check("pose_enc", out.pose_enc_list.last().unwrap().clone(), &o, "pose_enc", 6e-2);
        check("depth", out.depth.unwrap(), &o, "depth", 4e-2);
        check("depth_conf", out.depth_conf.unwrap(), &o, "depth_conf", 6e-2);
        check("world_points", out.world_points.unwrap(), &o, "world_points", 4e-2);
        check("world_points_conf", out.world_points_conf.unwrap(), &o, "world_points_conf", 6e-2);
    }
}
