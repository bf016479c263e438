//! The DPT head used for depth and world points: four token levels (normalised, projected,
//! position-embedded, resized), RefineNet fusion with residual conv units, upsampling to the
//! image size and `exp`/`inv_log` activations with `expp1` confidences.

use crate::nn::fast::{conv2d, conv2d_relu, conv2d_relu_conv2d, relu};
use crate::nn::resize::bilinear;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, PaddingConfig2d};
use burn::prelude::*;

/// The token norm's epsilon (PyTorch's LayerNorm default, as upstream).
const NORM_EPS: f64 = 1e-5;

#[derive(Config, Debug, PartialEq)]
pub struct DptHeadConfig {
    pub dim_in: usize,
    pub patch_size: usize,
    /// 2 for depth (+conf), 4 for world points (+conf).
    pub output_dim: usize,
    /// `exp` or `inv_log`.
    pub activation: String,
    pub features: usize,
    pub out_channels: [usize; 4],
    pub intermediate_layer_idx: [usize; 4],
    #[config(default = 32)]
    pub head_features_2: usize,
}

fn conv(i: usize, o: usize, k: usize, stride: usize, bias: bool) -> Conv2dConfig {
    Conv2dConfig::new([i, o], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
        .with_bias(bias)
}

/// `RCU(x) = conv2(relu(conv1(relu(x)))) + relu(x)`: upstream's in-place ReLU also rewrites the skip.
#[derive(Module, Debug)]
pub struct ResidualConvUnit<B: Backend> {
    pub conv1: Conv2d<B>,
    pub conv2: Conv2d<B>,
}

impl<B: Backend> ResidualConvUnit<B> {
    pub fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let r = relu(x);
        conv2d(&self.conv2, conv2d_relu(&self.conv1, r.clone())) + r
    }
}

#[derive(Module, Debug)]
pub struct FeatureFusionBlock<B: Backend> {
    pub res_conf_unit1: Option<ResidualConvUnit<B>>,
    pub res_conf_unit2: ResidualConvUnit<B>,
    pub out_conv: Conv2d<B>,
}

impl<B: Backend> FeatureFusionBlock<B> {
    /// `size`: target (h, w); `None` doubles the input.
    pub fn forward(&self, x: Tensor<B, 4>, skip: Option<Tensor<B, 4>>, size: Option<(usize, usize)>) -> Tensor<B, 4> {
        let mut o = x;
        if let (Some(rcu), Some(s)) = (&self.res_conf_unit1, skip) {
            o = o + rcu.forward(s);
        }
        let o = self.res_conf_unit2.forward(o);
        let [_, _, h, w] = o.dims();
        let (th, tw) = size.unwrap_or((2 * h, 2 * w));
        conv2d(&self.out_conv, bilinear(o, th, tw, true))
    }
}

#[derive(Module, Debug)]
pub struct Scratch<B: Backend> {
    pub layer1_rn: Conv2d<B>,
    pub layer2_rn: Conv2d<B>,
    pub layer3_rn: Conv2d<B>,
    pub layer4_rn: Conv2d<B>,
    pub refinenet1: FeatureFusionBlock<B>,
    pub refinenet2: FeatureFusionBlock<B>,
    pub refinenet3: FeatureFusionBlock<B>,
    pub refinenet4: FeatureFusionBlock<B>,
    pub output_conv1: Conv2d<B>,
    /// Upstream `output_conv2.0` (3×3) and `output_conv2.2` (1×1) around a ReLU.
    pub output_conv2_0: Conv2d<B>,
    pub output_conv2_2: Conv2d<B>,
}

/// Upstream `resize_layers`: 0 ConvT k4 s4, 1 ConvT k2 s2, 2 identity, 3 Conv k3 s2 p1.
#[derive(Module, Debug)]
pub struct ResizeLayers<B: Backend> {
    pub l0: ConvTranspose2d<B>,
    pub l1: ConvTranspose2d<B>,
    pub l3: Conv2d<B>,
}

#[derive(Module, Debug)]
pub struct DptHead<B: Backend> {
    pub norm: LayerNorm<B>,
    pub projects: Vec<Conv2d<B>>,
    pub resize_layers: ResizeLayers<B>,
    pub scratch: Scratch<B>,
    pub patch_size: usize,
    pub intermediate_layer_idx: [usize; 4],
    pub inv_log: bool,
}

impl DptHeadConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> DptHead<B> {
        let (f, oc) = (self.features, self.out_channels);
        let ffb = |res: bool| FeatureFusionBlock {
            res_conf_unit1: res.then(|| ResidualConvUnit {
                conv1: conv(f, f, 3, 1, true).init(device),
                conv2: conv(f, f, 3, 1, true).init(device),
            }),
            res_conf_unit2: ResidualConvUnit {
                conv1: conv(f, f, 3, 1, true).init(device),
                conv2: conv(f, f, 3, 1, true).init(device),
            },
            out_conv: conv(f, f, 1, 1, true).init(device),
        };
        DptHead {
            norm: LayerNormConfig::new(self.dim_in).with_epsilon(NORM_EPS).init(device),
            projects: oc.iter().map(|&o| conv(self.dim_in, o, 1, 1, true).init(device)).collect(),
            resize_layers: ResizeLayers {
                l0: ConvTranspose2dConfig::new([oc[0], oc[0]], [4, 4]).with_stride([4, 4]).init(device),
                l1: ConvTranspose2dConfig::new([oc[1], oc[1]], [2, 2]).with_stride([2, 2]).init(device),
                l3: conv(oc[3], oc[3], 3, 2, true).init(device),
            },
            scratch: Scratch {
                layer1_rn: conv(oc[0], f, 3, 1, false).init(device),
                layer2_rn: conv(oc[1], f, 3, 1, false).init(device),
                layer3_rn: conv(oc[2], f, 3, 1, false).init(device),
                layer4_rn: conv(oc[3], f, 3, 1, false).init(device),
                refinenet1: ffb(true),
                refinenet2: ffb(true),
                refinenet3: ffb(true),
                refinenet4: ffb(false),
                output_conv1: conv(f, f / 2, 3, 1, true).init(device),
                output_conv2_0: conv(f / 2, self.head_features_2, 3, 1, true).init(device),
                output_conv2_2: conv(self.head_features_2, self.output_dim, 1, 1, true).init(device),
            },
            patch_size: self.patch_size,
            intermediate_layer_idx: self.intermediate_layer_idx,
            inv_log: self.activation == "inv_log",
        }
    }
}

/// `x + 0.1 · sincos(uv)` with the upstream UV grid (aspect ratio W/H of the image).
fn apply_pos_embed<B: Backend>(x: Tensor<B, 4>, img_w: usize, img_h: usize) -> Tensor<B, 4> {
    let [n, c, h, w] = x.dims();
    let ar = img_w as f64 / img_h as f64;
    let diag = (ar * ar + 1.0).sqrt();
    let (sx, sy) = (ar / diag, 1.0 / diag);
    let lin = |span: f64, k: usize| -> Vec<f64> {
        let (lo, hi) = (-span * (k as f64 - 1.0) / k as f64, span * (k as f64 - 1.0) / k as f64);
        (0..k).map(|i| if k > 1 { lo + (hi - lo) * i as f64 / (k as f64 - 1.0) } else { lo }).collect()
    };
    let (xs, ys) = (lin(sx, w), lin(sy, h));
    let half = c / 2;
    let q = half / 2;
    let omega: Vec<f64> = (0..q).map(|k| 1.0 / 100f64.powf(k as f64 / (half as f64 / 2.0))).collect();
    // sin/cos of each column's x and each row's y once (they do not depend on the other
    // coordinate), then spread: c·h·w writes instead of c·h·w sin/cos pairs.
    let table = |ps: &[f64]| -> Vec<[f32; 2]> {
        ps.iter()
            .flat_map(|&p| omega.iter().map(move |&o| [(0.1 * (p * o).sin()) as f32, (0.1 * (p * o).cos()) as f32]))
            .collect()
    };
    let (tx, ty) = (table(&xs), table(&ys));
    let mut emb = vec![0f32; c * h * w];
    for k in 0..q {
        for yi in 0..h {
            let row = |ch: usize| ((ch * h) + yi) * w;
            for xi in 0..w {
                let [sx, cx] = tx[xi * q + k];
                let [sy, cy] = ty[yi * q + k];
                emb[row(k) + xi] = sx;
                emb[row(q + k) + xi] = cx;
                emb[row(half + k) + xi] = sy;
                emb[row(half + q + k) + xi] = cy;
            }
        }
    }
    // The add on `[n, c·h·w]` against one `[1, c·h·w]` row: flex's rank-2 broadcast, not its
    // strided walk over an expanded rank-4 operand.
    let e = crate::nn::cast_like(Tensor::<B, 1>::from_floats(emb.as_slice(), &x.device()), x.dtype())
        .reshape([1, c * h * w]);
    (x.reshape([n, c * h * w]) + e).reshape([n, c, h, w])
}

impl<B: Backend> DptHead<B> {
    /// tokens: aggregator outputs `[B, S, P, 2C]`; returns (`[B, S, H, W, output_dim−1]`, conf `[B, S, H, W]`).
    pub fn forward(
        &self,
        tokens: &[Tensor<B, 4>],
        img_h: usize,
        img_w: usize,
        patch_start_idx: usize,
    ) -> (Tensor<B, 5>, Tensor<B, 4>) {
        let [b, s, p, c] = tokens[0].dims();
        let (h, w) = (img_h / self.patch_size, img_w / self.patch_size);
        let mut levels = vec![];
        for (i, &l) in self.intermediate_layer_idx.iter().enumerate() {
            let x = tokens[l].clone().narrow(2, patch_start_idx, p - patch_start_idx).reshape([b * s, h * w, c]);
            let x = crate::nn::fast::layer_norm(&self.norm, NORM_EPS, x).swap_dims(1, 2).reshape([b * s, c, h, w]);
            let x = apply_pos_embed(conv2d(&self.projects[i], x), img_w, img_h);
            levels.push(match i {
                0 => crate::nn::fast::conv_transpose2d(&self.resize_layers.l0, x),
                1 => crate::nn::fast::conv_transpose2d(&self.resize_layers.l1, x),
                2 => x,
                _ => conv2d(&self.resize_layers.l3, x),
            });
        }
        let sc = &self.scratch;
        let l1 = conv2d(&sc.layer1_rn, levels[0].clone());
        let l2 = conv2d(&sc.layer2_rn, levels[1].clone());
        let l3 = conv2d(&sc.layer3_rn, levels[2].clone());
        let l4 = conv2d(&sc.layer4_rn, levels[3].clone());
        let hw = |t: &Tensor<B, 4>| (t.dims()[2], t.dims()[3]);
        let o = sc.refinenet4.forward(l4, None, Some(hw(&l3)));
        let o = sc.refinenet3.forward(o, Some(l3.clone()), Some(hw(&l2)));
        let o = sc.refinenet2.forward(o, Some(l2.clone()), Some(hw(&l1)));
        let o = sc.refinenet1.forward(o, Some(l1), None);
        let o = conv2d(&sc.output_conv1, o);
        let o = apply_pos_embed(bilinear(o, h * self.patch_size, w * self.patch_size, true), img_w, img_h);
        let o = conv2d_relu_conv2d(&sc.output_conv2_0, &sc.output_conv2_2, o);
        let [_, ch, hh, ww] = o.dims();
        let fmap = o.permute([0, 2, 3, 1]);
        let xyz = fmap.clone().narrow(3, 0, ch - 1);
        let xyz = if self.inv_log { xyz.clone().sign() * (xyz.abs().exp() - 1.0) } else { xyz.exp() };
        let conf = fmap.narrow(3, ch - 1, 1).exp() + 1.0;
        (xyz.reshape([b, s, hh, ww, ch - 1]), conf.reshape([b, s, hh, ww]))
    }
}
