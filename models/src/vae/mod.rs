//! The Wan 2.1 VAE (diffusers `AutoencoderKLWan` names), computed on whole clips: the released
//! chunked encoding (frame 0, then 4-frame chunks with a 2-frame feature cache) equals causal
//! convolutions over the whole clip, with each `downsample3d` keeping frame 0 and running its
//! stride-2 time convolution over all frames, and each `upsample3d` passing frame 0 and running
//! its causal time convolution over frames 1… (the released cache starts empty there).
//! Tiled encode/decode (the released 256/192-px tiles with linear blending) is in `tiled`.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig, Conv3d, Conv3dConfig};
use burn::nn::{PaddingConfig2d, PaddingConfig3d};
use burn::prelude::*;
use burn::tensor::activation::{silu, softmax};

pub mod codec;
pub mod load;
pub mod tiled;
pub use load::load_vae;
pub use tiled::Tiling;

/// diffusers → burn names.
pub const KEYS: &[(&str, &str)] = &[(r"\.resample\.1\.", ".resample.")];

#[derive(Clone, Debug, PartialEq)]
pub struct WanVaeConfig {
    pub base_dim: usize,
    pub z_dim: usize,
    pub dim_mult: Vec<usize>,
    pub num_res_blocks: usize,
    pub temperal_downsample: Vec<bool>,
    pub latents_mean: Vec<f32>,
    pub latents_std: Vec<f32>,
}

/// Channel-wise L2 normalisation × √C × γ (`WanRMS_norm`, no bias); γ `[C, 1, 1, 1]`.
#[derive(Module, Debug)]
pub struct Rms<B: Backend> {
    pub gamma: Param<Tensor<B, 4>>,
}

impl<B: Backend> Rms<B> {
    fn new(c: usize, d: &B::Device) -> Self {
        Rms { gamma: Param::from_tensor(Tensor::ones([c, 1, 1, 1], d)) }
    }
    fn forward(&self, x: Tensor<B, 5>) -> Tensor<B, 5> {
        let c = x.dims()[1];
        let n = x.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-12);
        x / n * ((c as f64).sqrt()) * self.gamma.val().unsqueeze_dim::<5>(0)
    }
}

/// Same over a 2-D map, γ `[C, 1, 1]`.
#[derive(Module, Debug)]
pub struct Rms2<B: Backend> {
    pub gamma: Param<Tensor<B, 3>>,
}

fn causal<B: Backend>(conv: &Conv3d<B>, x: Tensor<B, 5>) -> Tensor<B, 5> {
    let kt = conv.weight.val().dims()[2];
    if kt == 1 {
        return conv.forward(x);
    }
    let [b, c, _, h, w] = x.dims();
    let pad = Tensor::zeros([b, c, kt - 1, h, w], &x.device());
    conv.forward(Tensor::cat(vec![pad, x], 2))
}

fn conv3<B: Backend>(i: usize, o: usize, k: usize, d: &B::Device) -> Conv3d<B> {
    Conv3dConfig::new([i, o], [k, k, k]).with_padding(PaddingConfig3d::Explicit(0, k / 2, k / 2)).init(d)
}

/// One entry of a block list: a residual block or a resample (upstream puts both in one list).
#[derive(Module, Debug)]
pub struct Item<B: Backend> {
    pub norm1: Option<Rms<B>>,
    pub conv1: Option<Conv3d<B>>,
    pub norm2: Option<Rms<B>>,
    pub conv2: Option<Conv3d<B>>,
    pub conv_shortcut: Option<Conv3d<B>>,
    pub resample: Option<Conv2d<B>>,
    pub time_conv: Option<Conv3d<B>>,
}

fn res<B: Backend>(i: usize, o: usize, d: &B::Device) -> Item<B> {
    Item {
        norm1: Some(Rms::new(i, d)),
        conv1: Some(conv3(i, o, 3, d)),
        norm2: Some(Rms::new(o, d)),
        conv2: Some(conv3(o, o, 3, d)),
        conv_shortcut: (i != o).then(|| conv3(i, o, 1, d)),
        resample: None,
        time_conv: None,
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Res,
    Down2d,
    Down3d,
    Up2d,
    Up3d,
}

fn per_frame<B: Backend>(x: Tensor<B, 5>, f: impl Fn(Tensor<B, 4>) -> Tensor<B, 4>) -> Tensor<B, 5> {
    let [b, c, t, h, w] = x.dims();
    let y = f(x.swap_dims(1, 2).reshape([b * t, c, h, w]));
    let [_, c2, h2, w2] = y.dims();
    y.reshape([b, t, c2, h2, w2]).swap_dims(1, 2)
}

impl<B: Backend> Item<B> {
    fn kind(&self) -> Kind {
        match (&self.conv1, &self.resample, &self.time_conv) {
            (Some(_), _, _) => Kind::Res,
            (None, Some(r), tc) => {
                let [o, i, _, _] = r.weight.val().dims();
                match (o < i, tc.is_some()) {
                    (true, true) => Kind::Up3d,
                    (true, false) => Kind::Up2d,
                    (false, true) => Kind::Down3d,
                    (false, false) => Kind::Down2d,
                }
            }
            _ => Kind::Res,
        }
    }
    fn forward(&self, x: Tensor<B, 5>) -> Tensor<B, 5> {
        match self.kind() {
            Kind::Res => {
                let h = match &self.conv_shortcut {
                    Some(c) => c.forward(x.clone()),
                    None => x.clone(),
                };
                let y = causal(
                    self.conv1.as_ref().expect("a residual block has norm1/conv1 and norm2/conv2"),
                    silu(self.norm1.as_ref().expect("a residual block has norm1/conv1 and norm2/conv2").forward(x)),
                );
                let y = causal(
                    self.conv2.as_ref().expect("a residual block has norm1/conv1 and norm2/conv2"),
                    silu(self.norm2.as_ref().expect("a residual block has norm1/conv1 and norm2/conv2").forward(y)),
                );
                y + h
            }
            Kind::Down2d | Kind::Down3d => {
                let r = self.resample.as_ref().expect("a resampling block has its resample layers");
                // ZeroPad2d(0, 1, 0, 1), then the stride-2 convolution.
                let y = per_frame(x, |f| {
                    let [n, c, h, w] = f.dims();
                    let f = Tensor::cat(vec![f, Tensor::zeros([n, c, h, 1], &r.weight.device())], 3);
                    let f = Tensor::cat(vec![f, Tensor::zeros([n, c, 1, w + 1], &r.weight.device())], 2);
                    r.forward(f)
                });
                match (&self.time_conv, y.dims()[2]) {
                    (Some(tc), t) if t > 1 => Tensor::cat(vec![y.clone().narrow(2, 0, 1), tc.forward(y)], 2),
                    _ => y,
                }
            }
            Kind::Up2d | Kind::Up3d => {
                let mut x = x;
                if let Some(tc) = &self.time_conv {
                    let t = x.dims()[2];
                    if t > 1 {
                        let rest = causal(tc, x.clone().narrow(2, 1, t - 1));
                        let [b, c2, tr, h, w] = rest.dims();
                        let c = c2 / 2;
                        // Channels [2, C] → frames interleaved (2t, 2t+1).
                        let rest =
                            rest.reshape([b, 2, c, tr, h, w]).permute([0, 2, 3, 1, 4, 5]).reshape([b, c, 2 * tr, h, w]);
                        x = Tensor::cat(vec![x.narrow(2, 0, 1), rest], 2);
                    }
                }
                let r = self.resample.as_ref().expect("a resampling block has its resample layers");
                per_frame(x, |f| {
                    let [n, c, h, w] = f.dims();
                    let up = f.reshape([n, c, h, 1, w, 1]).expand([n, c, h, 2, w, 2]).reshape([n, c, 2 * h, 2 * w]);
                    r.forward(up)
                })
            }
        }
    }
}

#[derive(Module, Debug)]
pub struct Attn<B: Backend> {
    pub norm: Rms2<B>,
    pub to_qkv: Conv2d<B>,
    pub proj: Conv2d<B>,
}

impl<B: Backend> Attn<B> {
    fn forward(&self, x: Tensor<B, 5>) -> Tensor<B, 5> {
        let id = x.clone();
        // The channel norm on the 5-D tensor, before the per-frame view (the same values). On
        // tch, burn-tch 0.21's `swap_dims` returns a view of `x`'s buffer marked unshared, so
        // the division, run after it, was written into `id` in place (the Wan VAE parity test
        // on tch: 3.6e-1).
        let c = x.dims()[1];
        let nrm = x.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-12);
        let x = x / nrm * ((c as f64).sqrt()) * self.norm.gamma.val().unsqueeze_dim::<4>(0).unsqueeze_dim::<5>(2);
        let y = per_frame(x, |f| {
            let [n, c, h, w] = f.dims();
            let qkv = self.to_qkv.forward(f).reshape([n, 3 * c, h * w]).swap_dims(1, 2); // [n, hw, 3c]
            let (q, k, v) = (qkv.clone().narrow(2, 0, c), qkv.clone().narrow(2, c, c), qkv.narrow(2, 2 * c, c));
            let a = softmax(q.matmul(k.swap_dims(1, 2)).div_scalar((c as f64).sqrt()), 2).matmul(v);
            self.proj.forward(a.swap_dims(1, 2).reshape([n, c, h, w]))
        });
        y + id
    }
}

#[derive(Module, Debug)]
pub struct Mid<B: Backend> {
    pub resnets: Vec<Item<B>>,
    pub attentions: Vec<Attn<B>>,
}

impl<B: Backend> Mid<B> {
    fn forward(&self, x: Tensor<B, 5>) -> Tensor<B, 5> {
        let x = self.resnets[0].forward(x);
        let x = self.attentions[0].forward(x);
        self.resnets[1].forward(x)
    }
}

#[derive(Module, Debug)]
pub struct UpBlock<B: Backend> {
    pub resnets: Vec<Item<B>>,
    pub upsamplers: Vec<Item<B>>,
}

#[derive(Module, Debug)]
pub struct Encoder<B: Backend> {
    pub conv_in: Conv3d<B>,
    pub down_blocks: Vec<Item<B>>,
    pub mid_block: Mid<B>,
    pub norm_out: Rms<B>,
    pub conv_out: Conv3d<B>,
}

#[derive(Module, Debug)]
pub struct Decoder<B: Backend> {
    pub conv_in: Conv3d<B>,
    pub mid_block: Mid<B>,
    pub up_blocks: Vec<UpBlock<B>>,
    pub norm_out: Rms<B>,
    pub conv_out: Conv3d<B>,
}

#[derive(Module, Debug)]
pub struct WanVae<B: Backend> {
    pub encoder: Encoder<B>,
    pub quant_conv: Conv3d<B>,
    pub post_quant_conv: Conv3d<B>,
    pub decoder: Decoder<B>,
}

fn mid<B: Backend>(c: usize, d: &B::Device) -> Mid<B> {
    let c2 = |i, o| Conv2dConfig::new([i, o], [1, 1]).init(d);
    Mid {
        resnets: vec![res(c, c, d), res(c, c, d)],
        attentions: vec![Attn {
            norm: Rms2 { gamma: Param::from_tensor(Tensor::ones([c, 1, 1], d)) },
            to_qkv: c2(c, 3 * c),
            proj: c2(c, c),
        }],
    }
}

fn resample<B: Backend>(i: usize, o: usize, down: bool, time: Option<(usize, usize, usize)>, d: &B::Device) -> Item<B> {
    let r = if down {
        Conv2dConfig::new([i, o], [3, 3]).with_stride([2, 2]).init(d)
    } else {
        Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(d)
    };
    let tc = time.map(|(a, b, s)| Conv3dConfig::new([a, b], [3, 1, 1]).with_stride([s, 1, 1]).init(d));
    Item { norm1: None, conv1: None, norm2: None, conv2: None, conv_shortcut: None, resample: Some(r), time_conv: tc }
}

impl WanVaeConfig {
    pub fn init<B: Backend>(&self, d: &B::Device) -> WanVae<B> {
        let b = self.base_dim;
        let dims: Vec<usize> = std::iter::once(b).chain(self.dim_mult.iter().map(|m| m * b)).collect();
        let mut down = vec![];
        for i in 0..self.dim_mult.len() {
            let (mut cin, cout) = (dims[i], dims[i + 1]);
            for _ in 0..self.num_res_blocks {
                down.push(res(cin, cout, d));
                cin = cout;
            }
            if i + 1 < self.dim_mult.len() {
                let t = self.temperal_downsample[i];
                down.push(resample(cout, cout, true, t.then_some((cout, cout, 2)), d));
            }
        }
        let top = *dims.last().expect("a tensor has at least one axis");
        let encoder = Encoder {
            conv_in: conv3(3, b, 3, d),
            down_blocks: down,
            mid_block: mid(top, d),
            norm_out: Rms::new(top, d),
            conv_out: conv3(top, 2 * self.z_dim, 3, d),
        };
        // Decoder: dims reversed, the temporal upsampling mirrors the downsampling.
        let rdims: Vec<usize> = std::iter::once(top).chain(self.dim_mult.iter().rev().map(|m| m * b)).collect();
        let up_t: Vec<bool> = self.temperal_downsample.iter().rev().copied().collect();
        let mut ups = vec![];
        for i in 0..self.dim_mult.len() {
            let cin0 = if i == 0 { rdims[0] } else { rdims[i] / 2 };
            let cout = rdims[i + 1];
            let mut resnets = vec![];
            let mut cin = cin0;
            for _ in 0..self.num_res_blocks + 1 {
                resnets.push(res(cin, cout, d));
                cin = cout;
            }
            let upsamplers = if i + 1 < self.dim_mult.len() {
                vec![resample(cout, cout / 2, false, up_t[i].then_some((cout, 2 * cout, 1)), d)]
            } else {
                vec![]
            };
            ups.push(UpBlock { resnets, upsamplers });
        }
        let last = *rdims.last().expect("a tensor has at least one axis");
        let decoder = Decoder {
            conv_in: conv3(self.z_dim, top, 3, d),
            mid_block: mid(top, d),
            up_blocks: ups,
            norm_out: Rms::new(last, d),
            conv_out: conv3(last, 3, 3, d),
        };
        let c1 = |c| Conv3dConfig::new([c, c], [1, 1, 1]).init(d);
        WanVae { encoder, quant_conv: c1(2 * self.z_dim), post_quant_conv: c1(self.z_dim), decoder }
    }
}

fn stats<B: Backend>(cfg: &WanVaeConfig, d: &B::Device) -> (Tensor<B, 5>, Tensor<B, 5>) {
    let n = cfg.latents_mean.len();
    let t = |v: &[f32]| Tensor::<B, 1>::from_floats(v, d).reshape([1, n, 1, 1, 1]);
    (t(&cfg.latents_mean), t(&cfg.latents_std))
}

impl<B: Backend> WanVae<B> {
    /// Posterior moments (mean ‖ logvar, before the clamp) `[B, 2z, 1 + (T−1)/4, H/8, W/8]`.
    pub fn encode_moments(&self, x: Tensor<B, 5>) -> Tensor<B, 5> {
        let e = &self.encoder;
        let mut h = causal(&e.conv_in, x);
        for it in &e.down_blocks {
            h = it.forward(h);
        }
        let h = e.mid_block.forward(h);
        let h = causal(&e.conv_out, silu(e.norm_out.forward(h)));
        self.quant_conv.forward(h)
    }
    /// (mean, logvar clamped to [−30, 20]) of the posterior.
    pub fn encode(&self, x: Tensor<B, 5>) -> (Tensor<B, 5>, Tensor<B, 5>) {
        let m = self.encode_moments(x);
        let z = m.dims()[1] / 2;
        (m.clone().narrow(1, 0, z), m.narrow(1, z, z).clamp(-30.0, 20.0))
    }
    /// (z − latents_mean) / latents_std per channel (what the DiT sees, σ_data = 1).
    pub fn normalize(&self, cfg: &WanVaeConfig, z: Tensor<B, 5>) -> Tensor<B, 5> {
        let (m, s) = stats::<B>(cfg, &z.device());
        (z - m) / s
    }
    /// The inverse of `normalize`.
    pub fn denormalize(&self, cfg: &WanVaeConfig, z: Tensor<B, 5>) -> Tensor<B, 5> {
        let (m, s) = stats::<B>(cfg, &z.device());
        z * s + m
    }
    /// Decode raw latents `[B, z, T, h, w]` to video in [−1, 1] (clamped, as the non-tiled path).
    pub fn decode(&self, z: Tensor<B, 5>) -> Tensor<B, 5> {
        self.decode_raw(z).clamp(-1.0, 1.0)
    }
    /// Decode without the final clamp.
    pub fn decode_raw(&self, z: Tensor<B, 5>) -> Tensor<B, 5> {
        let dcd = &self.decoder;
        let mut h = causal(&dcd.conv_in, self.post_quant_conv.forward(z));
        h = dcd.mid_block.forward(h);
        for ub in &dcd.up_blocks {
            for r in &ub.resnets {
                h = r.forward(h);
            }
            for u in &ub.upsamplers {
                h = u.forward(h);
            }
        }
        causal(&dcd.conv_out, silu(dcd.norm_out.forward(h)))
    }
}
