//! Two-layer GELU MLP (`fc1`, `fc2`).

use super::fast::{gelu, linear};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;

#[derive(Config, Debug)]
pub struct MlpConfig {
    pub dim: usize,
    pub hidden: usize,
    /// Output width (default: `dim`).
    #[config(default = "None")]
    pub out: Option<usize>,
}

#[derive(Module, Debug)]
pub struct Mlp<B: Backend> {
    pub fc1: Linear<B>,
    pub fc2: Linear<B>,
}

impl MlpConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Mlp<B> {
        Mlp {
            fc1: LinearConfig::new(self.dim, self.hidden).init(device),
            fc2: LinearConfig::new(self.hidden, self.out.unwrap_or(self.dim)).init(device),
        }
    }
}

impl<B: Backend> Mlp<B> {
    /// Exact (erf) GELU, as PyTorch's `nn.GELU()` default.
    pub fn forward<const D: usize>(&self, x: Tensor<B, D>) -> Tensor<B, D> {
        linear(&self.fc2, gelu(linear(&self.fc1, x)))
    }
}
