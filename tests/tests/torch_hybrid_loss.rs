//! `scripts/torch_hybrid_loss.py`, the PyTorch side of `train bench --what recon-step`, computes
//! the objective `train recon` optimises: on the same predictions and targets (two samples, one
//! simulated and one real, a partial mask) its objective, its reported depth / point `reg`
//! terms and its gradients w.r.t. the pose encoding and the four dense predictions equal those of
//! `train::recon::loss::objective` with the hybrid loss of `configs/recon/metric_vggt.toml`.
//! Run with torch from the LeRobot v3 venv. Tolerances: values 1e-4 relative, gradients 1e-4 of
//! the tensor's largest magnitude (both f32).

use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{Bool, TensorData};
use safetensors::{Dtype, tensor::TensorView};
use std::path::PathBuf;
use train::recon::loss::{Predictions, Targets, objective};

type A = Autodiff<Flex>;

/// Deterministic uniform numbers in [lo, hi) (the tests crate has no RNG dependency).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 40) as f32 / (1u64 << 24) as f32)
    }
    fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.next(lo, hi)).collect()
    }
}

const PREDICTED: [&str; 5] = ["pose_enc", "depth", "depth_conf", "world_points", "world_points_conf"];

const SCRIPT: &str = r#"
import json, sys, torch
from safetensors.torch import load_file
sys.path.insert(0, sys.argv[2])
from torch_hybrid_loss import hybrid
t = load_file(sys.argv[1])
p = {k: t[k].clone().requires_grad_(True) for k in ["pose_enc", "depth", "depth_conf", "world_points", "world_points_conf"]}
o = dict(p, pose_enc_list=[p["pose_enc"]])
loss, (dr, pr) = hybrid(o, t["gt_pose"], t["gt_depth"], t["gt_points"], t["mask"].bool(), t["sim"].bool())
loss.backward()
out = {"objective": loss.item(), "loss_reg_depth": float(dr), "loss_reg_point": float(pr)}
out.update({"grad_" + k: p[k].grad.flatten().tolist() for k in p})
print(json.dumps(out))
"#;

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn torch_hybrid_loss_matches_the_trainers_objective() {
    let (b, s, h, w) = (2, 3, 16, 20);
    let n = b * s * h * w;
    let mut r = Lcg(11);
    let mut host: Vec<(&str, Vec<usize>, Vec<f32>)> = vec![
        ("pose_enc", vec![b, s, 9], r.vec(b * s * 9, -1.0, 1.0)),
        ("depth", vec![b, s, h, w, 1], r.vec(n, 0.3, 1.8)),
        ("depth_conf", vec![b, s, h, w], r.vec(n, 1.0, 3.0)),
        ("world_points", vec![b, s, h, w, 3], r.vec(3 * n, -1.5, 1.5)),
        ("world_points_conf", vec![b, s, h, w], r.vec(n, 1.0, 3.0)),
        ("gt_pose", vec![b, s, 9], r.vec(b * s * 9, -1.0, 1.0)),
        ("gt_depth", vec![b, s, h, w, 1], r.vec(n, 0.5, 1.5)),
        ("gt_points", vec![b, s, h, w, 3], r.vec(3 * n, -1.0, 1.0)),
    ];
    let mask: Vec<bool> = (0..n).map(|_| r.next(0.0, 1.0) < 0.8).collect();
    let sim = vec![true, false];
    host.push(("mask", vec![b, s, h, w], mask.iter().map(|&m| m as u8 as f32).collect()));

    // The inputs, for the PyTorch side (mask and sim as u8).
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("inputs.safetensors");
    let u8s = |v: &[bool]| v.iter().map(|&x| x as u8).collect::<Vec<u8>>();
    let (mask_u8, sim_u8) = (u8s(&mask), u8s(&sim));
    let f32s: Vec<(String, Vec<usize>, Vec<u8>)> =
        host.iter().filter(|t| t.0 != "mask").map(|(k, sh, v)| (k.to_string(), sh.clone(), f32_bytes(v))).collect();
    let mut views: Vec<(String, TensorView)> = f32s
        .iter()
        .map(|(k, sh, bytes)| (k.clone(), TensorView::new(Dtype::F32, sh.clone(), bytes).expect("view")))
        .collect();
    views.push(("mask".into(), TensorView::new(Dtype::U8, vec![b, s, h, w], &mask_u8).expect("view")));
    views.push(("sim".into(), TensorView::new(Dtype::U8, vec![b], &sim_u8).expect("view")));
    safetensors::serialize_to_file(views, None, &file).expect("write inputs");

    // Ours.
    let dev = Default::default();
    let get = |name: &str| host.iter().find(|t| t.0 == name).expect("input");
    let t5 = |name: &str| {
        let (_, sh, v) = get(name);
        Tensor::<A, 5>::from_data(TensorData::new(v.clone(), sh.clone()), &dev).require_grad()
    };
    let t4 = |name: &str| {
        let (_, sh, v) = get(name);
        Tensor::<A, 4>::from_data(TensorData::new(v.clone(), sh.clone()), &dev).require_grad()
    };
    let t3 = |name: &str| {
        let (_, sh, v) = get(name);
        Tensor::<A, 3>::from_data(TensorData::new(v.clone(), sh.clone()), &dev)
    };
    let p = Predictions {
        pose_enc_list: vec![t3("pose_enc").require_grad()],
        depth: t5("depth"),
        depth_conf: t4("depth_conf"),
        world_points: t5("world_points"),
        world_points_conf: t4("world_points_conf"),
    };
    let t = Targets::<A> {
        depth: t5("gt_depth"),
        world_points: t5("gt_points"),
        mask: Tensor::<A, 4, Bool>::from_data(TensorData::new(mask.clone(), [b, s, h, w]), &dev),
        pose_enc: t3("gt_pose"),
        is_sim: sim.clone(),
        frame0_valid: vec![true; b],
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg: train::recon::config::ReconConfig =
        data::config::load(&root.join("configs/recon/metric_vggt.toml"), &[]).expect("config").parse().expect("parse");
    let l = objective(&p, &t, &cfg.loss);
    let values = l.values();
    let grads = l.objective.backward();

    // Theirs.
    let py = r2e2r_tests::lerobot3_python();
    let scripts = root.join("scripts");
    let out = r2e2r_tests::run_script(&py, SCRIPT, &[file.to_str().unwrap(), scripts.to_str().unwrap()]);
    let j: serde_json::Value = serde_json::from_str(out.lines().last().unwrap_or_default()).expect("json");

    for name in ["objective", "loss_reg_depth", "loss_reg_point"] {
        let ours = values.iter().find(|v| v.0 == name).expect("term").1;
        let theirs = j[name].as_f64().unwrap_or_else(|| panic!("{name} missing from the script's output"));
        let rel = (ours - theirs).abs() / theirs.abs().max(1e-12);
        assert!(rel < 1e-4, "{name}: ours {ours} against PyTorch {theirs} (rel {rel:.2e})");
    }
    let grad = |name: &str| -> (Vec<usize>, Vec<f32>) {
        let g = match name {
            "depth" => p.depth.grad(&grads).map(|g| g.into_data()),
            "world_points" => p.world_points.grad(&grads).map(|g| g.into_data()),
            "depth_conf" => p.depth_conf.grad(&grads).map(|g| g.into_data()),
            "world_points_conf" => p.world_points_conf.grad(&grads).map(|g| g.into_data()),
            _ => p.pose_enc_list[0].grad(&grads).map(|g| g.into_data()),
        }
        .unwrap_or_else(|| panic!("no gradient for {name}"));
        (g.shape.to_vec(), g.to_vec::<f32>().expect("f32"))
    };
    for name in PREDICTED {
        let (shape, ours) = grad(name);
        let theirs: Vec<f32> = j[format!("grad_{name}")]
            .as_array()
            .unwrap_or_else(|| panic!("grad_{name} missing"))
            .iter()
            .map(|x| x.as_f64().expect("number") as f32)
            .collect();
        let err = r2e2r_tests::rel_max_err(&format!("grad {name}"), &shape, &ours, &shape, &theirs);
        assert!(err < 1e-4, "grad {name}: {err:.2e} of its scale");
    }
}
