//! Metric-VGGT training objectives, one module per term:
//!
//! - `kind = "hybrid"`: the authors' released objective (Metric-VGGT `train.py`):
//!   `L = w_cam·camera + w_pt·conf_point + w_d·conf_depth + w_grad·(grad_depth + grad_point)`,
//!   camera over frames with the released per-frame weights on sim samples only, depth on real
//!   and sim, points on sim only, no scale normalisation, no quantile filter; the plain `reg`
//!   terms are reported, not optimised (as released).
//! - `kind = "vggt"`: upstream VGGT's `MultitaskLoss` (camera over refinement iterations,
//!   `conf + reg + grad` for depth and points with the 0.98 quantile filter), on ground truth
//!   normalised by the first camera and, with `vggt_scale_by_points`, by the point scale.
//!
//! Both read the same [`Predictions`] and [`Targets`], and training calls [`objective`].

pub mod camera;
pub mod gradient;
pub mod gradient_host;
pub mod regression;
pub mod regression_host;
pub mod util;

use crate::recon::gt::Batch;
use burn::prelude::*;
use burn::tensor::{Bool, TensorData};
use camera::{CameraConfig, released_camera, upstream_camera};
use gradient::GradKind;
use regression::{RegConfig, released_term, upstream_term};

/// What the network predicts (the fields of `models::vggt::VggtOutput` the losses use).
pub struct Predictions<B: Backend> {
    /// Pose encoding after each refinement iteration, `[B, S, 9]`.
    pub pose_enc_list: Vec<Tensor<B, 3>>,
    /// `[B, S, H, W, 1]`
    pub depth: Tensor<B, 5>,
    /// `[B, S, H, W]`
    pub depth_conf: Tensor<B, 4>,
    /// `[B, S, H, W, 3]`
    pub world_points: Tensor<B, 5>,
    /// `[B, S, H, W]`
    pub world_points_conf: Tensor<B, 4>,
}

impl<B: Backend> Predictions<B> {
    pub fn from_output(o: models::vggt::VggtOutput<B>) -> Option<Self> {
        Some(Predictions {
            pose_enc_list: o.pose_enc_list,
            depth: o.depth?,
            depth_conf: o.depth_conf?,
            world_points: o.world_points?,
            world_points_conf: o.world_points_conf?,
        })
    }
}

/// Ground truth as tensors, from a (normalised) [`Batch`].
pub struct Targets<B: Backend> {
    /// `[B, S, H, W, 1]`
    pub depth: Tensor<B, 5>,
    /// `[B, S, H, W, 3]`
    pub world_points: Tensor<B, 5>,
    /// `[B, S, H, W]`
    pub mask: Tensor<B, 4, Bool>,
    /// `[B, S, 9]`
    pub pose_enc: Tensor<B, 3>,
    pub is_sim: Vec<bool>,
    /// Frame 0 of the sequence has more than 100 valid pixels (upstream's camera validity).
    pub frame0_valid: Vec<bool>,
}

impl<B: Backend> Targets<B> {
    pub fn from_batch(bt: &Batch, device: &B::Device) -> Self {
        let (b, s, h, w) = (bt.b, bt.s, bt.h, bt.w);
        fn f<B: Backend, const D: usize>(v: &[f32], shape: [usize; D], device: &B::Device) -> Tensor<B, D> {
            Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
        }
        let hw = h * w;
        let frame0_valid =
            (0..b).map(|i| bt.point_masks[i * s * hw..][..hw].iter().filter(|&&m| m).count() > 100).collect();
        Targets {
            depth: f(&bt.depths, [b, s, h, w, 1], device),
            world_points: f(&bt.world_points, [b, s, h, w, 3], device),
            mask: Tensor::<B, 1, Bool>::from_data(
                TensorData::new(bt.point_masks.clone(), [bt.point_masks.len()]),
                device,
            )
            .reshape([b, s, h, w]),
            pose_enc: f(&bt.pose_encoding(), [b, s, 9], device),
            is_sim: bt.is_sim.clone(),
            frame0_valid,
        }
    }

    /// The mask restricted to simulated samples.
    pub fn sim_mask(&self) -> Tensor<B, 4, Bool> {
        let [b, s, h, w] = self.mask.dims();
        let sel: Vec<bool> = self.is_sim.clone();
        let sel = Tensor::<B, 1, Bool>::from_data(TensorData::new(sel, [b]), &self.mask.device())
            .reshape([b, 1, 1, 1])
            .expand([b, s, h, w]);
        self.mask.clone().bool_and(sel)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    Hybrid,
    Vggt,
}

/// Every weight and switch of both objectives.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    pub kind: LossKind,
    pub camera: f64,
    pub depth: f64,
    pub point: f64,
    pub gradient: f64,
    /// `hybrid`: per-frame camera weights (released `[0.2, 1, 1]` for 3 frames; other frame
    /// counts fall back to `0.6^(S−1−i)`).
    pub camera_frame_weights: Vec<f64>,
    pub conf_alpha: f64,
    pub conf_gamma: f64,
    /// `vggt`: divide the ground truth by the mean point distance (upstream: true; metric: false).
    pub vggt_scale_by_points: bool,
    pub vggt_camera_gamma: f64,
    pub vggt_depth_gradient: GradKind,
    pub vggt_point_gradient: GradKind,
    pub vggt_valid_range: f64,
}

/// Named loss values (for logging) and the objective to minimise.
pub struct LossTerms<B: Backend> {
    pub objective: Tensor<B, 1>,
    pub terms: Vec<(&'static str, Tensor<B, 1>)>,
}

impl<B: Backend> LossTerms<B> {
    /// Host values of every term, objective first.
    pub fn values(&self) -> Vec<(&'static str, f64)> {
        std::iter::once(("objective", &self.objective))
            .chain(self.terms.iter().map(|(n, t)| (*n, t)))
            .map(|(n, t)| (n, t.clone().into_scalar().elem::<f64>()))
            .collect()
    }
}

/// The configured objective.
pub fn objective<B: Backend>(p: &Predictions<B>, t: &Targets<B>, cfg: &LossConfig) -> LossTerms<B> {
    match cfg.kind {
        LossKind::Hybrid => hybrid(p, t, cfg),
        LossKind::Vggt => vggt(p, t, cfg),
    }
}

fn hybrid<B: Backend>(p: &Predictions<B>, t: &Targets<B>, cfg: &LossConfig) -> LossTerms<B> {
    let cam = released_camera(
        p.pose_enc_list.last().expect("camera head").clone(),
        t.pose_enc.clone(),
        &t.is_sim,
        &cfg.camera_frame_weights,
    );
    let d = released_term(
        p.depth.clone(),
        t.depth.clone(),
        t.mask.clone(),
        p.depth_conf.clone(),
        cfg.conf_gamma,
        cfg.conf_alpha,
        true,
    );
    let pt = released_term(
        p.world_points.clone(),
        t.world_points.clone(),
        t.sim_mask(),
        p.world_points_conf.clone(),
        cfg.conf_gamma,
        cfg.conf_alpha,
        true,
    );
    let objective = cam.camera.clone() * cfg.camera
        + pt.conf.clone() * cfg.point
        + d.conf.clone() * cfg.depth
        + (d.grad.clone() + pt.grad.clone()) * cfg.gradient;
    LossTerms {
        objective,
        terms: vec![
            ("loss_camera", cam.camera),
            ("loss_T", cam.t),
            ("loss_R", cam.r),
            ("loss_FL", cam.fl),
            ("loss_conf_depth", d.conf),
            ("loss_reg_depth", d.reg),
            ("loss_grad_depth", d.grad),
            ("loss_conf_point", pt.conf),
            ("loss_reg_point", pt.reg),
            ("loss_grad_point", pt.grad),
        ],
    }
}

fn vggt<B: Backend>(p: &Predictions<B>, t: &Targets<B>, cfg: &LossConfig) -> LossTerms<B> {
    let cc = CameraConfig { gamma: cfg.vggt_camera_gamma, weight_trans: 1.0, weight_rot: 1.0, weight_focal: 0.5 };
    let cam = upstream_camera(&p.pose_enc_list, t.pose_enc.clone(), &t.frame0_valid, &cc);
    let rc = |g: GradKind| RegConfig {
        gamma: cfg.conf_gamma,
        alpha: cfg.conf_alpha,
        gradient: g,
        valid_range: cfg.vggt_valid_range,
    };
    let d = upstream_term(
        p.depth.clone(),
        t.depth.clone(),
        t.mask.clone(),
        p.depth_conf.clone(),
        &rc(cfg.vggt_depth_gradient),
    );
    let pt = upstream_term(
        p.world_points.clone(),
        t.world_points.clone(),
        t.mask.clone(),
        p.world_points_conf.clone(),
        &rc(cfg.vggt_point_gradient),
    );
    let objective = cam.camera.clone() * cfg.camera
        + (d.conf.clone() + d.reg.clone() + d.grad.clone() * cfg.gradient) * cfg.depth
        + (pt.conf.clone() + pt.reg.clone() + pt.grad.clone() * cfg.gradient) * cfg.point;
    LossTerms {
        objective,
        terms: vec![
            ("loss_camera", cam.camera),
            ("loss_T", cam.t),
            ("loss_R", cam.r),
            ("loss_FL", cam.fl),
            ("loss_conf_depth", d.conf),
            ("loss_reg_depth", d.reg),
            ("loss_grad_depth", d.grad),
            ("loss_conf_point", pt.conf),
            ("loss_reg_point", pt.reg),
            ("loss_grad_point", pt.grad),
        ],
    }
}
