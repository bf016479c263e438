//! Parity of the VGGT aggregator (DINOv2 patch embed + alternating attention) against every
//! `vggt_*` fixture: the model is built from the fixture's `config.json`, loaded from its
//! `weights.safetensors` through the same import path as real checkpoints, and compared stage by
//! stage. Tolerance: max abs error ≤ 1e-4 of the reference tensor's max abs (f32).

use burn::prelude::*;
use models::vggt::{AggregatorConfig, import::load_safetensors};
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

const TOL: f64 = 1e-4;

fn full_config(dir: &std::path::Path) -> models::vggt::VggtConfig {
    models::vggt::VggtConfig::from_reference_file(&dir.join("config.json")).unwrap_or_else(|e| panic!("{e}"))
}

fn config(dir: &std::path::Path) -> AggregatorConfig {
    full_config(dir).aggregator
}

/// The fixture's input images as `[B, S, 3, H, W]`: upstream writes `[S, 3, H, W]` (one scene)
/// or batched `[B, S, 3, H, W]`.
fn images(dir: &std::path::Path, dev: &burn::tensor::Device<B>) -> Tensor<B, 5> {
    let (shape, img) = read_tensor(&dir.join("inputs.safetensors"), "images");
    let b5: [usize; 5] = match shape.len() {
        4 => [1, shape[0], shape[1], shape[2], shape[3]],
        5 => [shape[0], shape[1], shape[2], shape[3], shape[4]],
        n => panic!("{}: `images` has rank {n} (want [S,3,H,W] or [B,S,3,H,W])", dir.display()),
    };
    Tensor::<B, 1>::from_floats(img.as_slice(), dev).reshape(b5)
}

fn check<const D: usize>(stage: &str, got: Tensor<B, D>, file: &std::path::Path, name: &str) {
    let (ws, wv) = read_tensor(file, name);
    let gs = got.dims().to_vec();
    let gv: Vec<f32> = got.into_data().to_vec().unwrap();
    let e = rel_max_err(stage, &gs, &gv, &ws, &wv);
    assert!(e <= TOL, "{stage}: relative max error {e:.2e} > {TOL:.0e}");
    println!("{stage}: relative max error {e:.2e}");
}

#[test]
fn aggregator_matches_every_vggt_fixture() {
    for dir in fixture_dirs("vggt_") {
        let cfg = config(&dir);
        let dev = device();
        let mut agg = cfg.init::<B>(&dev);
        load_safetensors(
            &mut agg,
            &dir.join("weights.safetensors"),
            "aggregator.",
            &["camera_head.", "depth_head.", "point_head.", "track_head."],
        )
        .expect("fixture weights load");
        let images = images(&dir, &dev);
        let out = agg.forward(images);
        let o = dir.join("outputs.safetensors");
        check("dino_x_prenorm", out.dino.x_prenorm, &o, "dino_x_prenorm");
        check("dino_x_norm_patchtokens", out.dino.x_norm_patchtokens, &o, "dino_x_norm_patchtokens");
        assert_eq!(out.patch_start_idx, cfg.patch_start_idx());
        assert_eq!(out.tokens.len(), cfg.depth);
        for (i, t) in out.tokens.into_iter().enumerate() {
            check(&format!("aggregated_tokens.{i}"), t, &o, &format!("aggregated_tokens.{i}"));
        }
    }
}

#[test]
fn batches_are_independent_and_wrong_checkpoints_are_refused() {
    for dir in &fixture_dirs("vggt_") {
        let cfg = config(dir);
        let dev = device();
        let mut agg = cfg.init::<B>(&dev);
        let w = dir.join("weights.safetensors");
        load_safetensors(&mut agg, &w, "aggregator.", &["camera_head.", "depth_head.", "point_head.", "track_head."])
            .unwrap();
        let one = images(dir, &dev);
        let other = one.clone().flip([1]);
        let both = Tensor::cat(vec![one.clone(), other.clone()], 0);
        let a = agg.forward(one).tokens.pop().unwrap();
        let b = agg.forward(other).tokens.pop().unwrap();
        let ab = agg.forward(both).tokens.pop().unwrap();
        let d0: f32 = (ab.clone().narrow(0, 0, 1) - a).abs().max().into_scalar();
        let d1: f32 = (ab.narrow(0, 1, 1) - b).abs().max().into_scalar();
        assert!(d0 < 1e-5 && d1 < 1e-5, "batch rows must not mix: {d0} {d1}");

        // A deeper model than the file: the missing parameters are listed.
        let mut deeper = AggregatorConfig { depth: cfg.depth + 1, ..config(dir) }.init::<B>(&dev);
        let e = load_safetensors(&mut deeper, &w, "aggregator.", &["camera_head.", "depth_head.", "point_head."])
            .unwrap_err()
            .to_string();
        assert!(e.contains("weights.safetensors") && e.contains(&format!("frame_blocks.{}", cfg.depth)), "{e}");
        // Keys outside the allow-list are unused: an error naming them.
        let mut agg2 = cfg.init::<B>(&dev);
        let e =
            load_safetensors(&mut agg2, &w, "aggregator.", &["camera_head.", "point_head."]).unwrap_err().to_string();
        assert!(e.contains("depth_head."), "{e}");
    }
}

#[test]
fn camera_head_iterations_match_every_vggt_fixture() {
    use models::vggt::CameraHeadConfig;
    for dir in fixture_dirs("vggt_") {
        let cfg = config(&dir);
        let hc: CameraHeadConfig = full_config(&dir).camera_head.expect("config.json: camera_head");
        let dev = device();
        let w = dir.join("weights.safetensors");
        let mut head = hc.init::<B>(&dev);
        load_safetensors(&mut head, &w, "camera_head.", &["aggregator.", "depth_head.", "point_head.", "track_head."])
            .expect("camera head loads");
        // Feed the reference aggregator output so the head is tested on its own.
        let o = dir.join("outputs.safetensors");
        let (ts, tv) = read_tensor(&o, &format!("aggregated_tokens.{}", cfg.depth - 1));
        let tokens = Tensor::<B, 1>::from_floats(tv.as_slice(), &dev).reshape([ts[0], ts[1], ts[2], ts[3]]);
        let iters = head.forward(tokens);
        assert_eq!(iters.len(), hc.num_iterations);
        for (i, p) in iters.into_iter().enumerate() {
            check(&format!("pose_enc_iter{i}"), p, &o, &format!("pose_enc_iter{i}"));
        }
    }
}

#[test]
fn depth_and_point_heads_match_every_vggt_fixture() {
    use models::vggt::DptHeadConfig;
    for dir in fixture_dirs("vggt_") {
        let cfg = config(&dir);
        let full = full_config(&dir);
        let dev = device();
        let o = dir.join("outputs.safetensors");
        let tokens: Vec<Tensor<B, 4>> = (0..cfg.depth)
            .map(|i| {
                let (ts, tv) = read_tensor(&o, &format!("aggregated_tokens.{i}"));
                Tensor::<B, 1>::from_floats(tv.as_slice(), &dev).reshape([ts[0], ts[1], ts[2], ts[3]])
            })
            .collect();
        let is = images(&dir, &dev).dims();
        for (key, out, conf) in
            [("depth_head", "depth", "depth_conf"), ("point_head", "world_points", "world_points_conf")]
        {
            let hc: DptHeadConfig = if key == "depth_head" { full.depth_head.clone() } else { full.point_head.clone() }
                .unwrap_or_else(|| panic!("config.json: {key}"));
            let mut head = hc.init::<B>(&dev);
            let others: Vec<String> = ["aggregator.", "camera_head.", "depth_head.", "point_head.", "track_head."]
                .iter()
                .filter(|p| !p.starts_with(key))
                .map(|s| s.to_string())
                .collect();
            let others: Vec<&str> = others.iter().map(String::as_str).collect();
            load_safetensors(&mut head, &dir.join("weights.safetensors"), &format!("{key}."), &others)
                .unwrap_or_else(|e| panic!("{key}: {e}"));
            let (pred, c) = head.forward(&tokens, is[3], is[4], cfg.patch_start_idx());
            check(out, pred, &o, out);
            check(conf, c, &o, conf);
        }
    }
}

#[test]
fn pose_decoding_and_unprojection_match_every_vggt_fixture() {
    use models::vggt::pose::{pose_encoding_to_extri_intri, unproject_depth};
    for dir in fixture_dirs("vggt_") {
        let dev = device();
        let o = dir.join("outputs.safetensors");
        let (es, ev) = read_tensor(&o, "pose_enc");
        let enc = Tensor::<B, 1>::from_floats(ev.as_slice(), &dev).reshape([es[0], es[1], es[2]]);
        let (ds, dv) = read_tensor(&o, "depth");
        let (extr, intr) = pose_encoding_to_extri_intri(enc, ds[2], ds[3]);
        check("extrinsic_from_pose_enc", extr.clone(), &o, "extrinsic_from_pose_enc");
        check("intrinsic_from_pose_enc", intr.clone(), &o, "intrinsic_from_pose_enc");
        let depth = Tensor::<B, 1>::from_floats(dv.as_slice(), &dev).reshape([ds[0], ds[1], ds[2], ds[3]]);
        check("world_points_from_depth", unproject_depth(depth, extr, intr), &o, "world_points_from_depth");
    }
}

#[test]
fn whole_model_matches_every_vggt_fixture_through_one_import() {
    use models::vggt::VggtConfig;
    for dir in fixture_dirs("vggt_") {
        let dev = device();
        // The tiny preset is the fixture's size; the aggregator part is also rebuilt from config.json.
        let cfg: VggtConfig = full_config(&dir);
        let mut m = cfg.init::<B>(&dev);
        m.load_safetensors(&dir.join("weights.safetensors")).expect("whole checkpoint loads");
        let out = m.forward(images(&dir, &dev));
        let o = dir.join("outputs.safetensors");
        check("pose_enc", out.pose_enc_list.last().unwrap().clone(), &o, "pose_enc");
        check("depth", out.depth.unwrap(), &o, "depth");
        check("depth_conf", out.depth_conf.unwrap(), &o, "depth_conf");
        check("world_points", out.world_points.unwrap(), &o, "world_points");
        check("world_points_conf", out.world_points_conf.unwrap(), &o, "world_points_conf");
    }
}

#[test]
fn export_uses_upstream_names_and_reloads_to_the_same_outputs() {
    use models::vggt::VggtConfig;
    use models::vggt::import::export_safetensors;
    for dir in &fixture_dirs("vggt_") {
        let dev = device();
        let cfg: VggtConfig = full_config(dir);
        let mut m = cfg.init::<B>(&dev);
        m.load_safetensors(&dir.join("weights.safetensors")).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("exported.safetensors");
        export_safetensors(&m, &out).unwrap();
        // Same key set and shapes as the upstream file.
        let names = |p: &std::path::Path| -> std::collections::BTreeMap<String, Vec<usize>> {
            let b = std::fs::read(p).unwrap();
            let st = safetensors::SafeTensors::deserialize(&b).unwrap();
            st.tensors().into_iter().map(|(k, v)| (k, v.shape().to_vec())).collect()
        };
        assert_eq!(names(&out), names(&dir.join("weights.safetensors")));
        let (ws, wv) = read_tensor(&dir.join("weights.safetensors"), "camera_head.pose_branch.fc1.weight");
        let (es, ev) = read_tensor(&out, "camera_head.pose_branch.fc1.weight");
        assert_eq!((ws, &wv), (es, &ev), "Linear weights are written back [out, in]");
        let mut back = cfg.init::<B>(&dev);
        back.load_safetensors(&out).unwrap();
        let x = images(dir, &dev);
        let d: f32 = (m.forward(x.clone()).depth.unwrap() - back.forward(x).depth.unwrap()).abs().max().into_scalar();
        assert_eq!(d, 0.0);
    }
}

#[test]
fn pytorch_pickle_checkpoints_load_as_plain_and_wrapped_state_dicts() {
    use data::torch_pt::{PtTensor, write_state_dict};
    use models::vggt::VggtConfig;
    for dir in &fixture_dirs("vggt_") {
        let dev = device();
        let cfg: VggtConfig = full_config(dir);
        // The fixture's tensors re-saved as torch pickles: `model.pt` layout and the authors'
        // `{"model_state_dict": …}` layout.
        let bytes = std::fs::read(dir.join("weights.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut entries: Vec<(String, PtTensor)> = st
            .tensors()
            .into_iter()
            .map(|(k, v)| {
                (
                    k,
                    PtTensor {
                        shape: v.shape().to_vec(),
                        data: v
                            .data()
                            .chunks_exact(4)
                            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                            .collect(),
                    },
                )
            })
            .collect();
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        let tmp = tempfile::tempdir().unwrap();
        let plain = tmp.path().join("model.pt");
        let wrapped = tmp.path().join("metric_vggt_cotrain.pth");
        write_state_dict(&plain, &entries, None).unwrap();
        write_state_dict(&wrapped, &entries, Some("model_state_dict")).unwrap();
        let x = images(dir, &dev);
        let o = dir.join("outputs.safetensors");
        for p in [&plain, &wrapped] {
            let mut m = cfg.init::<B>(&dev);
            m.load_checkpoint(p).unwrap_or_else(|e| panic!("{e}"));
            check("depth via .pt", m.forward(x.clone()).depth.unwrap(), &o, "depth");
        }
        // A checkpoint missing a tensor names it.
        entries.retain(|(k, _)| k != "depth_head.norm.weight");
        write_state_dict(&plain, &entries, None).unwrap();
        let e = cfg.init::<B>(&dev).load_checkpoint(&plain).unwrap_err().to_string();
        assert!(e.contains("model.pt") && e.contains("depth_head.norm"), "{e}");
    }
}

#[test]
fn tiny_preset_is_the_fixture_size_and_burnpack_round_trips() {
    use models::import::save_burnpack;
    use models::vggt::VggtConfig;
    for dir in &fixture_dirs("vggt_") {
        let cfg = full_config(dir);
        if dir.file_name().is_some_and(|n| n == "vggt_A") {
            assert_eq!(cfg, VggtConfig::tiny(), "VggtConfig::tiny() is the vggt_A size (every module)");
        }
        let dev = device();
        let mut m = cfg.init::<B>(&dev);
        m.load_checkpoint(&dir.join("weights.safetensors")).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let bpk = tmp.path().join("vggt_tiny.bpk");
        save_burnpack(&m, &bpk).unwrap();
        let mut back = cfg.init::<B>(&dev);
        back.load_checkpoint(&bpk).unwrap();
        let x = images(dir, &dev);
        let a = m.forward(x.clone());
        let b = back.forward(x);
        let d: f32 = (a.world_points.unwrap() - b.world_points.unwrap()).abs().max().into_scalar();
        assert_eq!(d, 0.0);
        // A .bpk of another size is refused with the missing keys named.
        let depth = cfg.aggregator.depth;
        let mut other = VggtConfig {
            aggregator: models::vggt::AggregatorConfig { depth: depth + 1, ..cfg.aggregator.clone() },
            ..cfg.clone()
        }
        .init::<B>(&dev);
        let e = other.load_checkpoint(&bpk).unwrap_err().to_string();
        assert!(e.contains("vggt_tiny.bpk") && e.contains(&format!("frame_blocks.{depth}")), "{e}");
    }
}

#[test]
fn whole_model_handles_batches_and_non_square_inputs() {
    use models::vggt::VggtConfig;
    for dir in &fixture_dirs("vggt_") {
        let dev = device();
        let cfg: VggtConfig = full_config(dir);
        let mut m = cfg.init::<B>(&dev);
        m.load_checkpoint(&dir.join("weights.safetensors")).unwrap();
        let one = images(dir, &dev);
        let a = m.forward(one.clone());
        let b = m.forward(Tensor::cat(vec![one.clone(), one.clone().flip([1])], 0));
        let d: f32 = (b.depth.clone().unwrap().narrow(0, 0, 1) - a.depth.unwrap()).abs().max().into_scalar();
        assert!(d < 1e-5, "batch row 0 equals the single run: {d}");
        let p: f32 = (b.pose_enc_list.last().unwrap().clone().narrow(0, 0, 1)
            - a.pose_enc_list.last().unwrap().clone())
        .abs()
        .max()
        .into_scalar();
        assert!(p < 1e-5, "{p}");
        // One patch row fewer and one more than the fixture (the position embedding is resized).
        let [_, s, _, h0, w0] = one.dims();
        let p = cfg.aggregator.dino.patch_size;
        let one = one.narrow(0, 0, 1);
        for (h, w) in [(h0 - p, w0), (h0 + p, w0)] {
            let x = one.clone().narrow(3, 0, h.min(h0)).narrow(4, 0, w);
            let x = if h > h0 { Tensor::cat(vec![x.clone(), x.narrow(3, 0, h - h0)], 3) } else { x };
            let o = m.forward(x);
            let depth = o.depth.unwrap();
            assert_eq!(depth.dims(), [1, s, h, w, 1]);
            assert_eq!(o.world_points.unwrap().dims(), [1, s, h, w, 3]);
            let finite = depth.into_data().to_vec::<f32>().unwrap().iter().all(|v| v.is_finite());
            assert!(finite, "{h}x{w}");
            assert_eq!(o.aggregated.tokens[0].dims()[2], cfg.aggregator.patch_start_idx() + (h / p) * (w / p));
        }
    }
}
