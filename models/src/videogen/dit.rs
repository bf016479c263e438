//! The multi-view Cosmos DiT blocks and output head (diffusers names; `to_out.0`, `ff.net.0.proj`
//! and `ff.net.2` remapped by `KEYS`), as the authors' `MultiViewCosmosTransformer3DModel`:
//! per block, adaLN-LoRA modulation `(shift, scale, gate) = chunk3(linear_2(linear_1(SiLU(et))) + temb)`
//! around a non-affine LayerNorm (ε 1e-6); self-attention with per-head RMS qk-norm (ε 1e-5) and
//! rotate-half RoPE, run jointly over all views (`(b v) l → b (v l)`) in blocks whose index is
//! divisible by `cross_view_every` and per view otherwise; text cross-attention with one text
//! sequence per sample shared by its views; exact-GELU MLP; then the adaLN output norm and
//! `proj_out`, unpatchified from (p_h, p_w, p_t, C).

use super::embed::RmsNorm;
use crate::nn::fast::{gelu, linear};
use crate::nn::host;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

/// diffusers → burn names of the blocks.
pub const KEYS: &[(&str, &str)] =
    &[(r"\.to_out\.0\.", ".to_out."), (r"\.ff\.net\.0\.proj\.", ".ff.proj_in."), (r"\.ff\.net\.2\.", ".ff.proj_out.")];

#[derive(Module, Debug)]
pub struct AdaLnLora<B: Backend> {
    pub linear_1: Linear<B>,
    pub linear_2: Linear<B>,
}

impl<B: Backend> AdaLnLora<B> {
    /// Modulation chunks `[BV·T, D]` from `et` `[BV, T, D]` plus `temb` `[BV, T, k·D]` (its
    /// first k·D channels), one row per latent frame.
    fn chunks(&self, et: Tensor<B, 3>, temb: Tensor<B, 3>) -> Vec<Tensor<B, 2>> {
        let [bv, t, d] = et.dims();
        let m = linear(&self.linear_2, linear(&self.linear_1, silu(et.reshape([bv * t, d]))));
        let k = m.dims()[1];
        let kt = temb.dims()[2];
        let temb = temb.reshape([bv * t, kt]);
        let temb = if k < temb.dims()[1] { temb.narrow(1, 0, k) } else { temb };
        (m + temb).chunk(k / d, 1)
    }
}

#[derive(Module, Debug)]
pub struct Attention<B: Backend> {
    pub to_q: Linear<B>,
    pub to_k: Linear<B>,
    pub to_v: Linear<B>,
    pub to_out: Linear<B>,
    pub norm_q: RmsNorm<B>,
    pub norm_k: RmsNorm<B>,
}

#[derive(Module, Debug)]
pub struct FeedForward<B: Backend> {
    pub proj_in: Linear<B>,
    pub proj_out: Linear<B>,
}

#[derive(Module, Debug)]
pub struct CosmosBlock<B: Backend> {
    pub norm1: AdaLnLora<B>,
    pub attn1: Attention<B>,
    pub norm2: AdaLnLora<B>,
    pub attn2: Attention<B>,
    pub norm3: AdaLnLora<B>,
    pub ff: FeedForward<B>,
}

#[derive(Module, Debug)]
pub struct OutHead<B: Backend> {
    pub norm_out: AdaLnLora<B>,
    pub proj_out: Linear<B>,
}

/// Sizes of the blocks.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockConfig {
    pub hidden: usize,
    pub heads: usize,
    pub text_dim: usize,
    pub lora: usize,
    pub mlp_ratio: f64,
    pub cross_view_every: usize,
}

impl BlockConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> CosmosBlock<B> {
        let d = self.hidden;
        let hd = d / self.heads;
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        let ada = || AdaLnLora { linear_1: lin(d, self.lora), linear_2: lin(self.lora, 3 * d) };
        let attn = |kv: usize| Attention {
            to_q: lin(d, d),
            to_k: lin(kv, d),
            to_v: lin(kv, d),
            to_out: lin(d, d),
            norm_q: RmsNorm::new(hd, device),
            norm_k: RmsNorm::new(hd, device),
        };
        let inner = (d as f64 * self.mlp_ratio) as usize;
        CosmosBlock {
            norm1: ada(),
            attn1: attn(d),
            norm2: ada(),
            attn2: attn(self.text_dim),
            norm3: ada(),
            ff: FeedForward { proj_in: lin(d, inner), proj_out: lin(inner, d) },
        }
    }
    pub fn init_head<B: Backend>(&self, out_features: usize, device: &B::Device) -> OutHead<B> {
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        OutHead {
            norm_out: AdaLnLora { linear_1: lin(self.hidden, self.lora), linear_2: lin(self.lora, 2 * self.hidden) },
            proj_out: lin(self.hidden, out_features),
        }
    }
}

fn layer_norm<B: Backend>(x: Tensor<B, 3>) -> Tensor<B, 3> {
    let mean = x.clone().mean_dim(2);
    let c = x - mean;
    let var = c.clone().powi_scalar(2).mean_dim(2);
    c / var.add_scalar(1e-6).sqrt()
}

/// `LN(x)·(1 + scale) + shift` of `x` `[BV, L, D]` with one modulation row `[BV·T, D]` per
/// latent frame (its L/T tokens); one fused kernel on flex (`nn::host`).
fn ada_norm<B: Backend>(x: Tensor<B, 3>, shift: Tensor<B, 2>, scale: Tensor<B, 2>) -> Tensor<B, 3> {
    let ([bv, l, d], g) = (x.dims(), shift.dims()[0]);
    let x = x.reshape([g, bv * l / g, d]);
    let y = host::ada_norm(x, shift, scale, 1e-6)
        .unwrap_or_else(|(x, sh, sc)| layer_norm(x) * (sc.unsqueeze_dim(1) + 1.0) + sh.unsqueeze_dim(1));
    y.reshape([bv, l, d])
}

/// `x + gate·f`, the gate `[BV·T, D]` per latent frame as in [`ada_norm`].
fn gated_add<B: Backend>(x: Tensor<B, 3>, gate: Tensor<B, 2>, f: Tensor<B, 3>) -> Tensor<B, 3> {
    let ([bv, l, d], g) = (x.dims(), gate.dims()[0]);
    let grouped = |t: Tensor<B, 3>| t.reshape([g, bv * l / g, d]);
    let y = host::gated_add(grouped(x), gate, grouped(f)).unwrap_or_else(|(x, g, f)| x + g.unsqueeze_dim(1) * f);
    y.reshape([bv, l, d])
}

fn rotate_half<B: Backend>(x: Tensor<B, 4>) -> Tensor<B, 4> {
    let d = x.dims()[3];
    let (a, b) = (x.clone().narrow(3, 0, d / 2), x.narrow(3, d / 2, d / 2));
    Tensor::cat(vec![b.neg(), a], 3)
}

/// softmax(q·kᵀ/√d)·v on `[B, H, L, d]`, in token layout `[B, L, H·dv]`.
/// On flex (with or without autodiff) our host kernel, which never holds the score matrix (the
/// 25 344-token cross-view blocks of the 2B model would need 16·25 344² scores) and has its own
/// block-wise backward (`nn::host`); on `Autodiff<LibTorch>` libtorch's attention; elsewhere
/// without autodiff the backend's fused attention, with autodiff (whose `attention` backward is
/// the decomposed form anyway) the written-out form below.
fn sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Tensor<B, 3> {
    let [b, h, l, d] = q.dims();
    let dv = v.dims()[3];
    let (q, k, v) = match host::sdpa(q, k, v) {
        Ok(o) => return o,
        Err(t) => t,
    };
    let o = if !B::ad_enabled(&q.device()) {
        let opts = burn::tensor::ops::AttentionModuleOptions {
            scale: Some(1.0 / (d as f64).sqrt()),
            softcap: None,
            is_causal: false,
        };
        burn::tensor::module::attention(q, k, v, None, None, opts)
    } else {
        let s = q.matmul(k.swap_dims(2, 3)).div_scalar((d as f64).sqrt());
        // The product form pays off where broadcasts are slow (flex); libtorch and the GPU
        // backends broadcast natively and run their own softmax faster.
        let s = if B::name(&s.device()).contains("flex") {
            softmax_rows(s)
        } else {
            burn::tensor::activation::softmax(s, 3)
        };
        s.matmul(v)
    };
    o.swap_dims(1, 2).reshape([b, l, h * dv])
}

/// Softmax over the last axis with the row statistics broadcast by matrix products (a column of
/// ones) instead of stride-0 views: on CPU backends a broadcast elementwise op and its backward
/// walk the score matrix element by element, a product with ones runs in the GEMM kernel, and
/// the backward of everything here is again products and contiguous elementwise ops. The row
/// maximum is a constant (softmax is shift-invariant, its gradient through the shift is zero).
pub fn softmax_rows<B: Backend>(x: Tensor<B, 4>) -> Tensor<B, 4> {
    let [b, h, _, n] = x.dims();
    let dev = x.device();
    let row = Tensor::<B, 4>::ones([1, 1, 1, n], &dev).expand([b, h, 1, n]);
    let col = Tensor::<B, 4>::ones([1, 1, n, 1], &dev).expand([b, h, n, 1]);
    let m = x.clone().detach().max_dim(3);
    let e = (x - m.matmul(row.clone())).exp();
    let s = e.clone().matmul(col);
    e / s.matmul(row)
}

/// Per-block taps for parity: (self-attention output, cross-attention output).
pub struct Taps<B: Backend> {
    pub attn1: Tensor<B, 3>,
    pub attn2: Tensor<B, 3>,
}

impl<B: Backend> Attention<B> {
    /// `[B, L, H·hd]` → normed (and rotated) heads `[B, H, L, hd]`; `rope` rows repeat every
    /// `P` tokens (one view's length when the views' tokens are concatenated).
    fn heads(
        &self,
        x: Tensor<B, 3>,
        l: &Linear<B>,
        norm: &RmsNorm<B>,
        h: usize,
        rope: Option<Rope<B>>,
    ) -> Tensor<B, 4> {
        let y = linear(l, x);
        host::qk_norm_rope(y, h, norm.weight.val(), rope, 1e-5).unwrap_or_else(|(y, _)| {
            let [n, len, c] = y.dims();
            let t = norm.forward(y.reshape([n, len, h, c / h]), 1e-5).swap_dims(1, 2);
            let Some((cos, sin)) = rope else { return t };
            let tile = |r: &Tensor<B, 2>| r.clone().repeat_dim(0, len / r.dims()[0]).reshape([1, 1, len, c / h]);
            t.clone() * tile(cos) + rotate_half(t) * tile(sin)
        })
    }
    /// Values `[B, L, H·hd]` → `[B, H, L, hd]`.
    fn values(&self, x: Tensor<B, 3>, h: usize) -> Tensor<B, 4> {
        let y = linear(&self.to_v, x);
        let [n, len, c] = y.dims();
        y.reshape([n, len, h, c / h]).swap_dims(1, 2)
    }
}

/// RoPE tables `(cos, sin)` `[P, head_dim]`.
type Rope<'a, B> = (&'a Tensor<B, 2>, &'a Tensor<B, 2>);

impl<B: Backend> CosmosBlock<B> {
    /// `x` `[BV, L, D]`; `et` `[BV, T, D]`, `temb` `[BV, T, 3D]` per latent frame (its L/T
    /// tokens); `rope` (cos, sin) `[L, head_dim]`; `text` `[B, L_txt, text_dim]`.
    pub fn forward(
        &self,
        x: Tensor<B, 3>,
        et: Tensor<B, 3>,
        temb: Tensor<B, 3>,
        rope: Rope<B>,
        text: &Tensor<B, 3>,
        heads: usize,
        views: usize,
        cross_view: bool,
    ) -> (Tensor<B, 3>, Taps<B>) {
        let [bv, l, dm] = x.dims();
        let b = bv / views;
        let m = self.norm1.chunks(et.clone(), temb.clone());
        let y = ada_norm(x.clone(), m[0].clone(), m[1].clone());
        let a = &self.attn1;
        // Jointly over the views — (b v) l → b (v l) — or per view; a free reshape either way.
        let (nb, nl) = if cross_view { (b, views * l) } else { (bv, l) };
        let y = y.reshape([nb, nl, dm]);
        let q = a.heads(y.clone(), &a.to_q, &a.norm_q, heads, Some(rope));
        let k = a.heads(y.clone(), &a.to_k, &a.norm_k, heads, Some(rope));
        let o = sdpa(q, k, a.values(y, heads)).reshape([bv, l, dm]);
        let attn1 = linear(&a.to_out, o);
        let x = gated_add(x, m[2].clone(), attn1.clone());
        // Cross-attention: one text sequence per sample, queries of all its views together.
        let m = self.norm2.chunks(et.clone(), temb.clone());
        let y = ada_norm(x.clone(), m[0].clone(), m[1].clone());
        let a = &self.attn2;
        let q = a.heads(y.reshape([b, views * l, dm]), &a.to_q, &a.norm_q, heads, None);
        let k = a.heads(text.clone(), &a.to_k, &a.norm_k, heads, None);
        let o = sdpa(q, k, a.values(text.clone(), heads)).reshape([bv, l, dm]);
        let attn2 = linear(&a.to_out, o);
        let x = gated_add(x, m[2].clone(), attn2.clone());
        let m = self.norm3.chunks(et, temb);
        let y = ada_norm(x.clone(), m[0].clone(), m[1].clone());
        let f = linear(&self.ff.proj_out, gelu(linear(&self.ff.proj_in, y)));
        (gated_add(x, m[2].clone(), f), Taps { attn1, attn2 })
    }
}

impl<B: Backend> OutHead<B> {
    /// (normed tokens, projected tokens) for `x` `[BV, L, D]`.
    pub fn forward(&self, x: Tensor<B, 3>, et: Tensor<B, 3>, temb: Tensor<B, 3>) -> (Tensor<B, 3>, Tensor<B, 3>) {
        let m = self.norm_out.chunks(et, temb);
        let y = ada_norm(x, m[0].clone(), m[1].clone());
        (y.clone(), linear(&self.proj_out, y))
    }
}

/// Tokens `[BV, T'·H'·W', p_h·p_w·p_t·C]` → `[BV, C, T, H, W]`.
pub fn unpatchify<B: Backend>(x: Tensor<B, 3>, grid: [usize; 3], patch: [usize; 3], c: usize) -> Tensor<B, 5> {
    let bv = x.dims()[0];
    let ([t, h, w], [pt, ph, pw]) = (grid, patch);
    let x: Tensor<B, 8> = x.reshape([bv, t, h, w, ph, pw, pt, c]);
    // → [BV, C, T', pt, H', ph, W', pw]
    x.permute([0, 7, 1, 6, 2, 4, 3, 5]).reshape([bv, c, t * pt, h * ph, w * pw])
}
