//! The input side of the multi-view Cosmos DiT (diffusers names, so the authors' checkpoint and
//! the fixture load with a one-line remap): patch embedding of the latents + condition mask +
//! padding mask, the timestep embedding with its adaLN-LoRA inputs, and the view embedding.
//! - `patch_embed.proj` (no bias) on channel-major patches (C, p_t, p_h, p_w); the padding mask is
//!   resized to the latent grid (nearest) and repeated over time;
//! - `time_embed`: s = [cos | sin](t·f_k), f_k = 10000^(−k/(D/2)); temb = linear_2(SiLU(linear_1(s)))
//!   (3D wide, no biases) and embedded_timestep = RMSNorm_1e-6(s)·weight;
//! - `view_ada.1(SiLU(view_embed[v]))`, added to temb for every token of view v.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::silu;

/// RMSNorm with an upstream-named `weight`.
#[derive(Module, Debug)]
pub struct RmsNorm<B: Backend> {
    pub weight: Param<Tensor<B, 1>>,
}

impl<B: Backend> RmsNorm<B> {
    pub fn new(dim: usize, device: &B::Device) -> Self {
        RmsNorm { weight: Param::from_tensor(Tensor::ones([dim], device)) }
    }
    pub fn forward<const D: usize>(&self, x: Tensor<B, D>, eps: f64) -> Tensor<B, D> {
        let rms = x.clone().powi_scalar(2).mean_dim(D - 1).add_scalar(eps).sqrt();
        let w = self.weight.val();
        let shape: [usize; D] = std::array::from_fn(|i| if i == D - 1 { w.dims()[0] } else { 1 });
        x / rms * w.reshape(shape)
    }
}

#[derive(Module, Debug)]
pub struct PatchEmbed<B: Backend> {
    pub proj: Linear<B>,
}

#[derive(Module, Debug)]
pub struct TimestepEmbedder<B: Backend> {
    pub linear_1: Linear<B>,
    pub linear_2: Linear<B>,
}

#[derive(Module, Debug)]
pub struct TimeEmbed<B: Backend> {
    pub t_embedder: TimestepEmbedder<B>,
    pub norm: RmsNorm<B>,
}

#[derive(Module, Debug)]
pub struct Embeddings<B: Backend> {
    pub patch_embed: PatchEmbed<B>,
    pub time_embed: TimeEmbed<B>,
    pub view_embed: Option<Param<Tensor<B, 2>>>,
    pub view_ada: Option<Linear<B>>,
}

/// Sizes of the input side.
#[derive(Clone, Debug, PartialEq)]
pub struct EmbedConfig {
    /// Latent + condition channels + the condition mask (the released 32).
    pub in_channels: usize,
    pub hidden: usize,
    pub patch: [usize; 3],
    pub concat_padding_mask: bool,
    /// Number of views with an embedding (None: no view embedding).
    pub views: Option<usize>,
}

/// diffusers → burn names.
pub const KEYS: &[(&str, &str)] = &[(r"^view_ada\.1\.", "view_ada.")];

impl EmbedConfig {
    pub fn patch_features(&self) -> usize {
        (self.in_channels + self.concat_padding_mask as usize) * self.patch.iter().product::<usize>()
    }
    pub fn init<B: Backend>(&self, device: &B::Device) -> Embeddings<B> {
        let d = self.hidden;
        let lin = |i, o, bias| LinearConfig::new(i, o).with_bias(bias).init(device);
        Embeddings {
            patch_embed: PatchEmbed { proj: lin(self.patch_features(), d, false) },
            time_embed: TimeEmbed {
                t_embedder: TimestepEmbedder { linear_1: lin(d, d, false), linear_2: lin(d, 3 * d, false) },
                norm: RmsNorm::new(d, device),
            },
            view_embed: self.views.map(|v| {
                Param::from_tensor(Tensor::random([v, d], burn::tensor::Distribution::Normal(0.0, 1.0), device))
            }),
            view_ada: self.views.map(|_| lin(d, 3 * d, true)),
        }
    }
}

/// [cos | sin] sinusoid of `t` (N) with `dim/2` frequencies 10000^(−k/(dim/2)): (N, dim).
pub fn sinusoid<B: Backend>(t: Tensor<B, 1>, dim: usize) -> Tensor<B, 2> {
    let half = dim / 2;
    let f: Vec<f32> = (0..half).map(|k| (-(10000f64.ln()) * k as f64 / half as f64).exp() as f32).collect();
    let n = t.dims()[0];
    let arg = t.reshape([n, 1])
        * Tensor::<B, 1>::from_floats(f.as_slice(), &Default::default())
            .to_device(&Default::default())
            .reshape([1, half]);
    Tensor::cat(vec![arg.clone().cos(), arg.sin()], 1)
}

impl<B: Backend> Embeddings<B> {
    pub fn patchify(
        &self,
        cfg: &EmbedConfig,
        x: Tensor<B, 5>,
        cond_mask: Tensor<B, 5>,
        padding: Option<Tensor<B, 4>>,
    ) -> Tensor<B, 5> {
        patchify(&self.patch_embed, cfg, x, cond_mask, padding)
    }
    pub fn time(&self, t: Tensor<B, 1>, dim: usize) -> (Tensor<B, 2>, Tensor<B, 2>) {
        time(&self.time_embed, t, dim)
    }
    pub fn view(&self, rows: usize) -> Option<Tensor<B, 2>> {
        view(self.view_embed.as_ref(), self.view_ada.as_ref(), rows)
    }
}

/// Patch tokens `[BV, T', H', W', D]` from `x` `[BV, C, T, H, W]` (latents and conditions), the
/// condition mask `[BV, 1, T, H, W]` and the padding mask `[1, 1, Hp, Wp]`.
pub fn patchify<B: Backend>(
    pe: &PatchEmbed<B>,
    cfg: &EmbedConfig,
    x: Tensor<B, 5>,
    cond_mask: Tensor<B, 5>,
    padding: Option<Tensor<B, 4>>,
) -> Tensor<B, 5> {
    {
        let [bv, _, t, h, w] = x.dims();
        let mut parts = vec![x, cond_mask];
        if cfg.concat_padding_mask {
            let p = padding.expect("concat_padding_mask needs a padding mask");
            let [_, _, ph, pw] = p.dims();
            // Nearest resize: source index ⌊dst·in/out⌋.
            let iy: Vec<i64> = (0..h).map(|y| (y * ph / h) as i64).collect();
            let ix: Vec<i64> = (0..w).map(|x| (x * pw / w) as i64).collect();
            let dev = p.device();
            let p = p
                .select(2, Tensor::<B, 1, Int>::from_ints(iy.as_slice(), &dev))
                .select(3, Tensor::<B, 1, Int>::from_ints(ix.as_slice(), &dev));
            parts.push(p.reshape([1, 1, 1, h, w]).expand([bv, 1, t, h, w]));
        }
        let x = Tensor::cat(parts, 1);
        let c = x.dims()[1];
        let [pt, ph, pw] = cfg.patch;
        // [BV, C, T', pt, H', ph, W', pw] → [BV, T', H', W', C, pt, ph, pw].
        let x: Tensor<B, 8> = x.reshape([bv, c, t / pt, pt, h / ph, ph, w / pw, pw]).permute([0, 2, 4, 6, 1, 3, 5, 7]);
        let x = x.reshape([bv, t / pt, h / ph, w / pw, c * pt * ph * pw]);
        crate::nn::fast::linear(&pe.proj, x)
    }
}

/// (temb `[N, 3D]`, embedded_timestep `[N, D]`) for per-frame timesteps `t` (N).
pub fn time<B: Backend>(te: &TimeEmbed<B>, t: Tensor<B, 1>, dim: usize) -> (Tensor<B, 2>, Tensor<B, 2>) {
    let s = sinusoid(t, dim);
    let temb = crate::nn::fast::linear(
        &te.t_embedder.linear_2,
        silu(crate::nn::fast::linear(&te.t_embedder.linear_1, s.clone())),
    );
    (temb, te.norm.forward(s, 1e-6))
}

/// `view_ada(SiLU(view_embed[v]))` for each row of a batch of `rows` (row = b·V + v): `[rows, 3D]`.
pub fn view<B: Backend>(
    view_embed: Option<&Param<Tensor<B, 2>>>,
    view_ada: Option<&Linear<B>>,
    rows: usize,
) -> Option<Tensor<B, 2>> {
    let (e, ada) = (view_embed?, view_ada?);
    let e = e.val();
    let v = e.dims()[0];
    let idx: Vec<i64> = (0..rows).map(|r| (r % v) as i64).collect();
    let picked = e.clone().select(0, Tensor::<B, 1, Int>::from_ints(idx.as_slice(), &e.device()));
    Some(crate::nn::fast::linear(ada, silu(picked)))
}
