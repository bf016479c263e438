//! A small visuomotor policy (ACT-style action chunking without the transformer), sized to train
//! on two CPU cores in minutes: each camera view goes through one shared CNN (three 3×3
//! convolutions with ReLU, 2×2 average pooling after the first two), then either a spatial
//! softmax (`encoder = "keypoints"`: per channel the expected image position of its activation,
//! as robomimic's and Diffusion Policy's visual encoders) or a third pooling and a flattening
//! (`"flatten"`), and a linear projection; the views' features and the normalised
//! proprioception are concatenated, and an MLP predicts the next `horizon` actions
//! (normalised), trained with an L1 loss as ACT is.

use crate::nn::fast;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::module::avg_pool2d;

#[derive(Config, Debug)]
pub struct PolicyConfig {
    /// Views per observation (head, hand_left, hand_right).
    #[config(default = 3)]
    pub views: usize,
    /// Image rows and columns (each divisible by 8).
    pub height: usize,
    pub width: usize,
    /// `observation.state` and `action` widths.
    pub state_dim: usize,
    pub action_dim: usize,
    /// Actions predicted per observation.
    #[config(default = 10)]
    pub horizon: usize,
    #[config(default = 16)]
    pub channels: usize,
    /// Features per view.
    #[config(default = 64)]
    pub features: usize,
    #[config(default = 256)]
    pub hidden: usize,
    /// `"keypoints"` (spatial softmax) or `"flatten"`.
    #[config(default = "String::from(\"keypoints\")")]
    pub encoder: String,
}

#[derive(Module, Debug)]
pub struct Policy<B: Backend> {
    pub conv1: Conv2d<B>,
    pub conv2: Conv2d<B>,
    pub conv3: Conv2d<B>,
    pub proj: Linear<B>,
    pub fc1: Linear<B>,
    pub fc2: Linear<B>,
    pub head: Linear<B>,
}

impl PolicyConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Policy<B> {
        let c = self.channels;
        let conv =
            |i, o| Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device);
        let flat = match self.encoder.as_str() {
            "flatten" => 2 * c * (self.height / 8) * (self.width / 8),
            _ => 2 * 2 * c,
        };
        Policy {
            conv1: conv(3, c),
            conv2: conv(c, 2 * c),
            conv3: conv(2 * c, 2 * c),
            proj: LinearConfig::new(flat, self.features).init(device),
            fc1: LinearConfig::new(self.views * self.features + self.state_dim, self.hidden).init(device),
            fc2: LinearConfig::new(self.hidden, self.hidden).init(device),
            head: LinearConfig::new(self.hidden, self.horizon * self.action_dim).init(device),
        }
    }

    /// The smallest useful size: 48×64 views, 16 state and action values.
    pub fn synth(height: usize, width: usize) -> PolicyConfig {
        PolicyConfig::new(height, width, 16, 16)
    }
}

impl<B: Backend> Policy<B> {
    /// `images` `[N, views, 3, H, W]` in [0, 1], `state` `[N, state_dim]` (normalised) →
    /// `[N, horizon, action_dim]` (normalised actions).
    pub fn forward(&self, cfg: &PolicyConfig, images: Tensor<B, 5>, state: Tensor<B, 2>) -> Tensor<B, 3> {
        let [n, v, _, h, w] = images.dims();
        let x = images.reshape([n * v, 3, h, w]) * 2.0 - 1.0;
        let block = |conv: &Conv2d<B>, x: Tensor<B, 4>| {
            let y = fast::relu(fast::conv2d(conv, x));
            avg_pool2d(y, [2, 2], [2, 2], [0, 0], true, false)
        };
        let x = block(&self.conv2, block(&self.conv1, x));
        let x = match cfg.encoder.as_str() {
            "flatten" => {
                let x = block(&self.conv3, x);
                let [_, c, hh, ww] = x.dims();
                x.reshape([n * v, c * hh * ww])
            }
            _ => keypoints(fast::conv2d(&self.conv3, x)),
        };
        let f = fast::relu(fast::linear(&self.proj, x));
        let f = f.reshape([n, v * cfg.features]);
        let z = Tensor::cat(vec![f, state], 1);
        let z = fast::relu(fast::linear(&self.fc1, z));
        let z = fast::relu(fast::linear(&self.fc2, z));
        fast::linear(&self.head, z).reshape([n, cfg.horizon, cfg.action_dim])
    }
}

/// Spatial softmax: `[N, C, H, W]` → `[N, 2C]`, per channel the softmax-weighted mean column
/// and row position, both in [−1, 1].
fn keypoints<B: Backend>(x: Tensor<B, 4>) -> Tensor<B, 2> {
    let [n, c, h, w] = x.dims();
    let dev = x.device();
    let p = burn::tensor::activation::softmax(x.reshape([n, c, h * w]), 2);
    let lin = |k: usize, m: usize| if m > 1 { 2.0 * k as f32 / (m - 1) as f32 - 1.0 } else { 0.0 };
    let xs: Vec<f32> = (0..h * w).map(|i| lin(i % w, w)).collect();
    let ys: Vec<f32> = (0..h * w).map(|i| lin(i / w, h)).collect();
    let grid = |g: Vec<f32>| Tensor::<B, 1>::from_floats(g.as_slice(), &dev).reshape([1, 1, h * w]);
    let ex = (p.clone() * grid(xs)).sum_dim(2).reshape([n, c]);
    let ey = (p * grid(ys)).sum_dim(2).reshape([n, c]);
    Tensor::cat(vec![ex, ey], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, Flex};

    #[test]
    fn shapes_and_a_gradient_step_lowers_the_loss() {
        type B = Autodiff<Flex>;
        let dev = Default::default();
        let cfg = PolicyConfig::synth(16, 24).with_horizon(4);
        let mut m = cfg.init::<B>(&dev);
        let img = Tensor::<B, 5>::random([2, 3, 3, 16, 24], burn::tensor::Distribution::Uniform(0.0, 1.0), &dev);
        let s = Tensor::<B, 2>::random([2, 16], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
        let target = Tensor::<B, 3>::random([2, 4, 16], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
        let loss = |m: &Policy<B>| (m.forward(&cfg, img.clone(), s.clone()) - target.clone()).abs().mean();
        assert_eq!(m.forward(&cfg, img.clone(), s.clone()).dims(), [2, 4, 16]);
        let l0: f32 = loss(&m).into_scalar();
        use burn::optim::{AdamConfig, GradientsParams, Optimizer};
        let mut opt = AdamConfig::new().init();
        for _ in 0..40 {
            let g = GradientsParams::from_grads(loss(&m).backward(), &m);
            m = opt.step(3e-3, m, g);
        }
        let l1: f32 = loss(&m).into_scalar();
        assert!(l1 < 0.5 * l0, "two samples are memorised: loss {l0} → {l1}");
    }

    #[test]
    fn keypoints_find_a_peak() {
        type B = Flex;
        let dev = Default::default();
        // One channel peaked at column 6 of 9, row 1 of 5; the other flat.
        let mut v = vec![0f32; 2 * 5 * 9];
        v[9 + 6] = 40.0;
        let x = Tensor::<B, 1>::from_floats(v.as_slice(), &dev).reshape([1, 2, 5, 9]);
        let k: Vec<f32> = super::keypoints(x).into_data().to_vec().unwrap();
        let want = [6.0 / 8.0 * 2.0 - 1.0, 0.0, 1.0 / 4.0 * 2.0 - 1.0, 0.0];
        for (a, b) in k.iter().zip(want) {
            assert!((a - b).abs() < 1e-4, "{k:?} vs {want:?}");
        }
    }
}

/// Per-component normalisation of state and action (`(x − mean) / std`), from the training
/// data; `std` is floored so that constant components (a fixed arm) stay finite.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Norm {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
}

/// The smallest `std` used: components that vary less are treated as constant.
pub const MIN_STD: f32 = 1e-2;

impl Norm {
    /// Mean and std (floored at `MIN_STD`) of every component of `rows`.
    pub fn moments(rows: &[Vec<f32>]) -> (Vec<f32>, Vec<f32>) {
        let d = rows.first().map_or(0, |r| r.len());
        let n = rows.len().max(1) as f64;
        let mean: Vec<f64> = (0..d).map(|k| rows.iter().map(|r| r[k] as f64).sum::<f64>() / n).collect();
        let std = (0..d)
            .map(|k| {
                ((rows.iter().map(|r| (r[k] as f64 - mean[k]).powi(2)).sum::<f64>() / n).sqrt() as f32).max(MIN_STD)
            })
            .collect();
        (mean.into_iter().map(|x| x as f32).collect(), std)
    }
    pub fn state(&self, s: &[f32]) -> Vec<f32> {
        s.iter().enumerate().map(|(k, x)| (x - self.state_mean[k]) / self.state_std[k]).collect()
    }
    pub fn action(&self, a: &[f32]) -> Vec<f32> {
        a.iter().enumerate().map(|(k, x)| (x - self.action_mean[k]) / self.action_std[k]).collect()
    }
    pub fn unaction(&self, a: &[f32]) -> Vec<f32> {
        a.iter().enumerate().map(|(k, x)| x * self.action_std[k] + self.action_mean[k]).collect()
    }
}

/// Files of a trained policy's run folder: `policy.json` (the config), `norm.json`, `model.bpk`.
pub const CONFIG_FILE: &str = "policy.json";
pub const NORM_FILE: &str = "norm.json";

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Data(#[from] data::DataError),
    #[error(transparent)]
    Import(#[from] crate::import::ImportError),
}

/// A trained policy loaded from its run folder.
pub fn load_run<B: Backend>(
    dir: &std::path::Path,
    device: &B::Device,
) -> Result<(PolicyConfig, Norm, Policy<B>), PolicyError> {
    let cp = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&cp).map_err(|e| data::DataError::io(&cp, e))?;
    let cfg: PolicyConfig = serde_json::from_str(&text).map_err(|e| data::DataError::invalid(&cp, e.to_string()))?;
    let norm: Norm = data::atomic::read_json(&dir.join(NORM_FILE))?;
    let mut m = cfg.init::<B>(device);
    crate::import::load_burnpack(&mut m, &dir.join("model.bpk"))?;
    Ok((cfg, norm, m))
}
