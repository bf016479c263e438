//! Pre-norm transformer block with optional LayerScale (DINOv2 / VGGT layout:
//! `norm1`, `attn`, `ls1`, `norm2`, `mlp`, `ls2`).

use super::attention::{Attention, AttentionConfig};
use super::fast::layer_norm;
use super::mlp::{Mlp, MlpConfig};
use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig};
use burn::prelude::*;

#[derive(Config, Debug)]
pub struct BlockConfig {
    pub dim: usize,
    pub num_heads: usize,
    #[config(default = 4.0)]
    pub mlp_ratio: f64,
    /// LayerScale initial value; `None` disables LayerScale.
    #[config(default = "None")]
    pub init_values: Option<f64>,
    #[config(default = 1e-6)]
    pub norm_eps: f64,
    #[config(default = true)]
    pub fused_attention: bool,
    #[config(default = false)]
    pub qk_norm: bool,
}

/// Per-channel scale `gamma` (named as upstream so weights load directly).
#[derive(Module, Debug)]
pub struct LayerScale<B: Backend> {
    pub gamma: Param<Tensor<B, 1>>,
}

impl<B: Backend> LayerScale<B> {
    pub fn forward<const D: usize>(&self, x: Tensor<B, D>) -> Tensor<B, D> {
        super::fast::scale_last(x, self.gamma.val())
    }
}

#[derive(Module, Debug)]
pub struct Block<B: Backend> {
    pub norm1: LayerNorm<B>,
    pub attn: Attention<B>,
    pub ls1: Option<LayerScale<B>>,
    pub norm2: LayerNorm<B>,
    pub mlp: Mlp<B>,
    pub ls2: Option<LayerScale<B>>,
    /// `norm1`'s and `norm2`'s epsilon (burn keeps LayerNorm's private; the host norm needs it).
    pub norm_eps: f64,
}

impl BlockConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Block<B> {
        let ls =
            || self.init_values.map(|v| LayerScale { gamma: Param::from_tensor(Tensor::full([self.dim], v, device)) });
        Block {
            norm1: LayerNormConfig::new(self.dim).with_epsilon(self.norm_eps).init(device),
            attn: AttentionConfig::new(self.dim, self.num_heads)
                .with_fused(self.fused_attention)
                .with_qk_norm(self.qk_norm)
                .init(device),
            ls1: ls(),
            norm2: LayerNormConfig::new(self.dim).with_epsilon(self.norm_eps).init(device),
            mlp: MlpConfig::new(self.dim, (self.dim as f64 * self.mlp_ratio) as usize).init(device),
            ls2: ls(),
            norm_eps: self.norm_eps,
        }
    }
}

impl<B: Backend> Block<B> {
    /// x: `[B, N, C]`.
    pub fn forward(&self, x: Tensor<B, 3>) -> Tensor<B, 3> {
        self.forward_rope(x, None)
    }

    /// With optional 2-D RoPE tables (see `Attention::forward_rope`).
    pub fn forward_rope(&self, x: Tensor<B, 3>, rope: Option<&(Tensor<B, 4>, Tensor<B, 4>)>) -> Tensor<B, 3> {
        let a = self.attn.forward_rope(layer_norm(&self.norm1, self.norm_eps, x.clone()), rope);
        let a = match &self.ls1 {
            Some(ls) => ls.forward(a),
            None => a,
        };
        let x = x + a;
        let m = self.mlp.forward(layer_norm(&self.norm2, self.norm_eps, x.clone()));
        let m = match &self.ls2 {
            Some(ls) => ls.forward(m),
            None => m,
        };
        x + m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, Flex};
    use burn::tensor::Distribution;

    #[test]
    fn block_is_residual_with_zero_layerscale_and_has_gradients() {
        let dev = Default::default();
        let cfg = BlockConfig::new(24, 3).with_init_values(Some(0.0));
        let blk: Block<Flex> = cfg.init(&dev);
        let x = Tensor::<Flex, 3>::random([1, 9, 24], Distribution::Normal(0.0, 1.0), &dev);
        let y = blk.forward(x.clone());
        let err: f32 = (y - x).abs().max().into_scalar();
        assert_eq!(err, 0.0, "LayerScale 0 makes the block the identity");

        let blk: Block<Autodiff<Flex>> = BlockConfig::new(24, 3).init(&dev);
        let x = Tensor::<Autodiff<Flex>, 3>::random([2, 9, 24], Distribution::Normal(0.0, 1.0), &dev);
        let grads = blk.forward(x).mean().backward();
        let g = blk.attn.qkv.weight.grad(&grads).expect("qkv has a gradient");
        let s: f32 = g.abs().sum().into_scalar();
        assert!(s.is_finite() && s > 0.0);
    }
}
