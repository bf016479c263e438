//! Multi-head self-attention with a fused qkv projection (timm/DINOv2 layout: `qkv`, `proj`).

use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::softmax;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

/// The q/k norms' epsilon (PyTorch's LayerNorm default, as upstream).
const QK_NORM_EPS: f64 = 1e-5;

#[derive(Config, Debug)]
pub struct AttentionConfig {
    pub dim: usize,
    pub num_heads: usize,
    #[config(default = true)]
    pub qkv_bias: bool,
    /// `true`: burn's fused `attention` op (flash kernel on flex/cubecl, SDPA on tch);
    /// `false`: softmax(q·kᵀ·s)·v written out. Autodiff always runs the written-out form.
    #[config(default = true)]
    pub fused: bool,
    /// Per-head LayerNorm on q and k (`q_norm`, `k_norm`, eps 1e-5), as VGGT's aggregator.
    #[config(default = false)]
    pub qk_norm: bool,
}

#[derive(Module, Debug)]
pub struct Attention<B: Backend> {
    pub qkv: Linear<B>,
    pub q_norm: Option<LayerNorm<B>>,
    pub k_norm: Option<LayerNorm<B>>,
    pub proj: Linear<B>,
    pub num_heads: usize,
    pub fused: bool,
}

impl AttentionConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Attention<B> {
        assert_eq!(self.dim % self.num_heads, 0, "dim {} not divisible by {} heads", self.dim, self.num_heads);
        Attention {
            qkv: LinearConfig::new(self.dim, 3 * self.dim).with_bias(self.qkv_bias).init(device),
            q_norm: self
                .qk_norm
                .then(|| LayerNormConfig::new(self.dim / self.num_heads).with_epsilon(QK_NORM_EPS).init(device)),
            k_norm: self
                .qk_norm
                .then(|| LayerNormConfig::new(self.dim / self.num_heads).with_epsilon(QK_NORM_EPS).init(device)),
            proj: LinearConfig::new(self.dim, self.dim).init(device),
            num_heads: self.num_heads,
            fused: self.fused,
        }
    }
}

impl<B: Backend> Attention<B> {
    /// `y` `[B, N, C]` (the q or k slice of the projection) → `[B, H, N, D]` with the per-head
    /// norm and the 2-D RoPE where given: one host op on Flex / `Autodiff<Flex>`
    /// (`host::ln_rope2d`), else written out.
    fn norm_rope(
        &self,
        mut y: Tensor<B, 3>,
        norm: Option<&LayerNorm<B>>,
        rope: Option<&(Tensor<B, 4>, Tensor<B, 4>)>,
    ) -> Tensor<B, 4> {
        let [b, n, c] = y.dims();
        let h = self.num_heads;
        if let Some(ln) = norm {
            // The norms are made with QK_NORM_EPS in `init` (burn keeps LayerNorm's epsilon private).
            match super::host::ln_rope2d(y, h, ln, QK_NORM_EPS as f32, rope.map(|(c, s)| (c, s))) {
                Ok(t) => return t,
                Err(back) => y = back,
            }
        }
        let mut t = y.reshape([b, n, h, c / h]).swap_dims(1, 2);
        if let Some(ln) = norm {
            t = super::fast::layer_norm(ln, QK_NORM_EPS, t);
        }
        if let Some((cos, sin)) = rope {
            t = super::rope2d::apply_rope2d(t, cos, sin);
        }
        t
    }

    /// Scaled dot-product attention on `[B, H, N, D]`.
    pub fn sdpa(&self, q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Tensor<B, 4> {
        if self.fused {
            attention(q, k, v, None, None, AttentionModuleOptions::default())
        } else {
            let d = q.dims()[3];
            let s = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (d as f64).sqrt());
            softmax(s, 3).matmul(v)
        }
    }

    /// x: `[B, N, C]` → `[B, N, C]`.
    pub fn forward(&self, x: Tensor<B, 3>) -> Tensor<B, 3> {
        self.forward_rope(x, None)
    }

    /// With optional 2-D RoPE tables `(cos, sin)` `[B, 1, N, head_dim]`, applied after qk-norm.
    pub fn forward_rope(&self, x: Tensor<B, 3>, rope: Option<&(Tensor<B, 4>, Tensor<B, 4>)>) -> Tensor<B, 3> {
        let [b, n, c] = x.dims();
        let h = self.num_heads;
        let qkv = super::fast::linear(&self.qkv, x);
        // Slice along the channel axis first (q | k | v blocks of C), then split heads.
        let part = |i: usize| qkv.clone().narrow(2, i * c, c);
        let q = self.norm_rope(part(0), self.q_norm.as_ref(), rope);
        let k = self.norm_rope(part(1), self.k_norm.as_ref(), rope);
        let v = part(2).reshape([b, n, h, c / h]).swap_dims(1, 2);
        let o = if self.fused {
            match super::host::sdpa(q, k, v) {
                Ok(o) => o,
                Err((q, k, v)) => self.sdpa(q, k, v).swap_dims(1, 2).reshape([b, n, c]),
            }
        } else {
            self.sdpa(q, k, v).swap_dims(1, 2).reshape([b, n, c])
        };
        super::fast::linear(&self.proj, o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn fused_and_written_out_attention_agree_and_rows_mix_tokens() {
        let dev = Default::default();
        let fused: Attention<Flex> = AttentionConfig::new(32, 4).init(&dev);
        let x = Tensor::<Flex, 3>::random([2, 17, 32], Distribution::Normal(0.0, 1.0), &dev);
        let a = fused.forward(x.clone());
        // Parameters initialise lazily: clone only after the first forward materialised them,
        // otherwise the clone draws its own random weights.
        let manual = Attention { fused: false, ..fused.clone() };
        let b = manual.forward(x.clone());
        a.clone().into_data().assert_approx_eq::<f32>(&b.into_data(), Tolerance::rel_abs(1e-4, 1e-5));
        // Changing one token changes every output token (global attention).
        let x2 = x.clone().slice_assign([0..1, 3..4, 0..32], Tensor::ones([1, 1, 32], &dev) * 5.0);
        let d = (fused.forward(x2) - a).abs().sum_dim(2).narrow(0, 0, 1).squeeze_dim::<2>(0);
        let min: f32 = d.min().into_scalar();
        assert!(min > 0.0);
    }
}
