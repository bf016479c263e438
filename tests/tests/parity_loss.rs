//! Parity of the Metric-VGGT losses with every `vggt_*` fixture's `loss.safetensors`: the
//! ground-truth normalisation (metric and upstream), the true pose encoding, every loss term and
//! variant, the 5/1/1 and 10/1/1 objectives, and the gradients of the paper objective w.r.t. the
//! predictions, all through `train::recon::{gt, loss}`, the code the training loop runs.
//! Tolerances: normalised GT 1e-5 of the tensor's scale; loss values 1e-4 relative (f32 against
//! the reference's float64 record); gradients 1e-4 of the tensor's scale.

use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use r2e2r_tests::{read_bool, read_f64_scalar, read_tensor, rel_max_err};
use std::path::Path;
use train::recon::gt::Batch;
use train::recon::loss::camera::{CameraConfig, upstream_camera};
use train::recon::loss::gradient::GradKind;
use train::recon::loss::regression::{RegConfig, upstream_term};
use train::recon::loss::{LossConfig, LossKind, Predictions, Targets, objective};

type A = Autodiff<Flex>;

fn raw_batch(f: &Path) -> Batch {
    let g = |n: &str| read_tensor(f, &format!("gt_raw.{n}"));
    let (ds, depths) = g("depths");
    let (_, masks) = read_bool(f, "gt_raw.point_masks");
    Batch {
        b: ds[0],
        s: ds[1],
        h: ds[2],
        w: ds[3],
        images: g("images").1,
        depths,
        extrinsics: g("extrinsics").1,
        intrinsics: g("intrinsics").1,
        cam_points: g("cam_points").1,
        world_points: g("world_points").1,
        point_masks: masks,
        is_sim: vec![true; ds[0]],
    }
}

fn tensor<const D: usize>(f: &Path, name: &str) -> Tensor<A, D> {
    let (s, v) = read_tensor(f, name);
    let shape: [usize; D] = s.try_into().unwrap_or_else(|_| panic!("{name}: rank"));
    Tensor::<A, D>::from_data(burn::tensor::TensorData::new(v, shape), &Default::default()).require_grad()
}

fn preds(f: &Path) -> Predictions<A> {
    Predictions {
        pose_enc_list: (0..4).map(|i| tensor(f, &format!("pred.pose_enc_iter{i}"))).collect(),
        depth: tensor(f, "pred.depth"),
        depth_conf: tensor(f, "pred.depth_conf"),
        world_points: tensor(f, "pred.world_points"),
        world_points_conf: tensor(f, "pred.world_points_conf"),
    }
}

fn flat<const D: usize>(t: Tensor<Flex, D>) -> Vec<f32> {
    t.into_data().into_vec().expect("f32")
}

fn close(name: &str, got: Tensor<A, 1>, want: f64) {
    let g = got.into_scalar().elem::<f64>();
    let err = (g - want).abs() / want.abs().max(1e-6);
    eprintln!("{name}: {g} vs {want} ({err:.1e})");
    assert!(err < 1e-4, "{name}: got {g}, reference {want} (rel err {err:.2e})");
}

fn config(kind: LossKind, cam: f64, scale: bool) -> LossConfig {
    LossConfig {
        kind,
        camera: cam,
        depth: 1.0,
        point: 1.0,
        gradient: 1.0,
        camera_frame_weights: vec![0.2, 1.0, 1.0],
        conf_alpha: 0.2,
        conf_gamma: 1.0,
        vggt_scale_by_points: scale,
        vggt_camera_gamma: 0.6,
        vggt_depth_gradient: GradKind::Grad,
        vggt_point_gradient: GradKind::Normal,
        vggt_valid_range: 0.98,
    }
}

#[test]
fn ground_truth_normalisation_and_pose_encoding_match_every_fixture() {
    for dir in r2e2r_tests::loss_fixture_dirs() {
        let f = dir.join("loss.safetensors");
        for (mode, scale) in [("gt_metric", false), ("gt_upstream", true)] {
            let mut b = raw_batch(&f);
            b.normalize(scale);
            for (name, got) in [
                ("extrinsics", &b.extrinsics),
                ("world_points", &b.world_points),
                ("depths", &b.depths),
                ("cam_points", &b.cam_points),
            ] {
                let (ws, want) = read_tensor(&f, &format!("{mode}.{name}"));
                let e = rel_max_err(name, &ws, got, &ws, &want);
                assert!(e < 1e-5, "{}: {mode}.{name}: {e:.2e}", dir.display());
            }
            let (ws, want) = read_tensor(&f, &format!("{mode}.pose_enc"));
            let e = rel_max_err("pose_enc", &ws, &b.pose_encoding(), &ws, &want);
            assert!(e < 1e-5, "{}: {mode}.pose_enc: {e:.2e}", dir.display());
        }
    }
}

#[test]
fn every_loss_term_and_objective_matches_every_fixture() {
    let dev = Default::default();
    for dir in r2e2r_tests::loss_fixture_dirs() {
        let f = dir.join("loss.safetensors");
        let p = preds(&f);
        for (mode, scale) in [("metric", false), ("upstream", true)] {
            let mut b = raw_batch(&f);
            b.normalize(scale);
            let t = Targets::<A>::from_batch(&b, &dev);
            let v = |k: &str| read_f64_scalar(&f, &format!("loss.{mode}.{k}"));
            let cc = CameraConfig { gamma: 0.6, weight_trans: 1.0, weight_rot: 1.0, weight_focal: 0.5 };
            for (name, valid) in [("camera", t.frame0_valid.clone()), ("camera_allvalid", vec![true; b.b])] {
                let c = upstream_camera(&p.pose_enc_list, t.pose_enc.clone(), &valid, &cc);
                close(&format!("{mode}.{name}.loss_camera"), c.camera, v(&format!("{name}.loss_camera")));
                close(&format!("{mode}.{name}.loss_T"), c.t, v(&format!("{name}.loss_T")));
                close(&format!("{mode}.{name}.loss_R"), c.r, v(&format!("{name}.loss_R")));
                close(&format!("{mode}.{name}.loss_FL"), c.fl, v(&format!("{name}.loss_FL")));
            }
            let rc = |g, q| RegConfig { gamma: 1.0, alpha: 0.2, gradient: g, valid_range: q };
            for (name, g, q) in [
                ("depth", GradKind::Grad, 0.98),
                ("depth_gradconf", GradKind::GradConf, 0.98),
                ("depth_noquantile", GradKind::Grad, -1.0),
            ] {
                let r =
                    upstream_term(p.depth.clone(), t.depth.clone(), t.mask.clone(), p.depth_conf.clone(), &rc(g, q));
                close(&format!("{mode}.{name}.conf"), r.conf, v(&format!("{name}.loss_conf_depth")));
                close(&format!("{mode}.{name}.reg"), r.reg, v(&format!("{name}.loss_reg_depth")));
                close(&format!("{mode}.{name}.grad"), r.grad, v(&format!("{name}.loss_grad_depth")));
            }
            for (name, g, q) in [
                ("point", GradKind::Normal, 0.98),
                ("point_normalconf", GradKind::NormalConf, 0.98),
                ("point_noquantile", GradKind::Normal, -1.0),
            ] {
                let r = upstream_term(
                    p.world_points.clone(),
                    t.world_points.clone(),
                    t.mask.clone(),
                    p.world_points_conf.clone(),
                    &rc(g, q),
                );
                close(&format!("{mode}.{name}.conf"), r.conf, v(&format!("{name}.loss_conf_point")));
                close(&format!("{mode}.{name}.reg"), r.reg, v(&format!("{name}.loss_reg_point")));
                close(&format!("{mode}.{name}.grad"), r.grad, v(&format!("{name}.loss_grad_point")));
            }
            let o5 = objective(&p, &t, &config(LossKind::Vggt, 5.0, scale));
            close(&format!("{mode}.objective 5/1/1"), o5.objective, v("objective_upstream_weights_5_1_1"));
            let o10 = objective(&p, &t, &config(LossKind::Vggt, 10.0, scale));
            close(&format!("{mode}.objective 10/1/1"), o10.objective.clone(), v("objective_paper_weights_10_1_1"));
            if mode == "metric" {
                let g = o10.objective.backward();
                let grad = |name: &str, got: Vec<f32>| {
                    let (ws, want) = read_tensor(&f, &format!("grad_metric_objective_paper.{name}"));
                    assert_eq!(got.len(), want.len(), "d objective / d {name}: element count");
                    let e = rel_max_err(name, &ws, &got, &ws, &want);
                    eprintln!("d objective / d {name}: max err / scale {e:.2e}");
                    assert!(e < 1e-4, "{}: d objective / d {name}: {e:.2e}", dir.display());
                };
                grad("depth", p.depth.grad(&g).map(flat).expect("d depth"));
                grad("depth_conf", p.depth_conf.grad(&g).map(flat).expect("d depth_conf"));
                grad("world_points", p.world_points.grad(&g).map(flat).expect("d points"));
                grad("world_points_conf", p.world_points_conf.grad(&g).map(flat).expect("d points conf"));
                for (i, pe) in p.pose_enc_list.iter().enumerate() {
                    grad(&format!("pose_enc_iter{i}"), pe.grad(&g).map(flat).expect("d pose"));
                }
            }
        }
    }
}
