//! The camera head: the last layer's camera token, 4 refinement iterations of an adaLN-modulated
//! trunk (attention across the frames of a sequence) predicting `absT_quaR_FoV` increments.

use crate::nn::fast::linear;
use crate::nn::{Block, BlockConfig, Mlp, MlpConfig};
use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, silu};

pub const POSE_DIM: usize = 9;

#[derive(Config, Debug, PartialEq)]
pub struct CameraHeadConfig {
    /// 2 × the aggregator width.
    pub dim_in: usize,
    pub trunk_depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    pub init_values: f64,
    pub num_iterations: usize,
}

#[derive(Module, Debug)]
pub struct CameraHead<B: Backend> {
    pub trunk: Vec<Block<B>>,
    pub token_norm: LayerNorm<B>,
    pub trunk_norm: LayerNorm<B>,
    pub empty_pose_tokens: Param<Tensor<B, 3>>,
    pub embed_pose: Linear<B>,
    /// Upstream `poseLN_modulation = Sequential(SiLU, Linear)`; SiLU is applied in `forward`.
    pub pose_ln_modulation: Linear<B>,
    pub pose_branch: Mlp<B>,
    pub num_iterations: usize,
}

impl CameraHeadConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> CameraHead<B> {
        let d = self.dim_in;
        CameraHead {
            trunk: (0..self.trunk_depth)
                .map(|_| {
                    BlockConfig::new(d, self.num_heads)
                        .with_mlp_ratio(self.mlp_ratio)
                        .with_init_values(Some(self.init_values))
                        .with_norm_eps(1e-5)
                        .init(device)
                })
                .collect(),
            token_norm: LayerNormConfig::new(d).with_epsilon(1e-5).init(device),
            trunk_norm: LayerNormConfig::new(d).with_epsilon(1e-5).init(device),
            empty_pose_tokens: Param::from_tensor(Tensor::zeros([1, 1, POSE_DIM], device)),
            embed_pose: LinearConfig::new(POSE_DIM, d).init(device),
            pose_ln_modulation: LinearConfig::new(d, 3 * d).init(device),
            pose_branch: MlpConfig::new(d, d / 2).with_out(Some(POSE_DIM)).init(device),
            num_iterations: self.num_iterations,
        }
    }
}

/// LayerNorm without affine parameters over the last dim.
fn plain_layer_norm<B: Backend>(x: Tensor<B, 3>, eps: f64) -> Tensor<B, 3> {
    let mean = x.clone().mean_dim(2);
    let c = x - mean;
    let var = c.clone().powf_scalar(2.0).mean_dim(2);
    c / (var + eps).sqrt()
}

/// `absT_quaR_FoV` activation: T and quaternion linear, FoV through ReLU.
pub fn activate_pose<B: Backend>(p: Tensor<B, 3>) -> Tensor<B, 3> {
    let t = p.clone().narrow(2, 0, 7);
    let fov = relu(p.narrow(2, 7, 2));
    Tensor::cat(vec![t, fov], 2)
}

impl<B: Backend> CameraHead<B> {
    /// tokens: the last aggregator layer `[B, S, P, 2C]` → one activated `[B, S, 9]` per iteration.
    pub fn forward(&self, tokens: Tensor<B, 4>) -> Vec<Tensor<B, 3>> {
        let [b, s, _, c] = tokens.dims();
        let t = crate::nn::fast::layer_norm(&self.token_norm, 1e-5, tokens.narrow(2, 0, 1).reshape([b, s, c]));
        // The same normalised tokens every iteration (upstream recomputes them each time).
        let nt = plain_layer_norm(t.clone(), 1e-6);
        let mut pred: Option<Tensor<B, 3>> = None;
        let mut out = vec![];
        for _ in 0..self.num_iterations {
            let inp = match &pred {
                None => linear(&self.embed_pose, self.empty_pose_tokens.val().expand([b, s, POSE_DIM])),
                Some(p) => linear(&self.embed_pose, p.clone().detach()),
            };
            let m = linear(&self.pose_ln_modulation, silu(inp));
            let mut h = crate::nn::host::gated_modulate(nt.clone(), m, t.clone()).unwrap_or_else(|(nt, m, t)| {
                let shift = m.clone().narrow(2, 0, c);
                let scale = m.clone().narrow(2, c, c);
                let gate = m.narrow(2, 2 * c, c);
                gate * (nt * (scale + 1.0) + shift) + t
            });
            for blk in &self.trunk {
                h = blk.forward(h);
            }
            let delta = self.pose_branch.forward(crate::nn::fast::layer_norm(&self.trunk_norm, 1e-5, h));
            let p = match pred {
                None => delta,
                Some(p) => p + delta,
            };
            out.push(activate_pose(p.clone()));
            pred = Some(p);
        }
        out
    }
}
