//! The alternating-attention aggregator: ImageNet normalisation, DINO patch tokens, a camera
//! token and register tokens per frame (index 0 for the first frame of each sequence, 1 for the
//! others), then `depth` pairs of frame-wise and global blocks with 2-D RoPE (patch (y, x) + 1,
//! special tokens at the origin, the same positions in every frame). Each pair appends
//! `cat(frame_out, global_out)` `[B, S, P, 2C]`.

use super::config::AggregatorConfig;
use super::dino::{Dino, DinoOut};
use crate::nn::rope2d::rope2d_tables;
use crate::nn::{Block, BlockConfig};
use burn::module::{Module, Param};
use burn::prelude::*;

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

#[derive(Module, Debug)]
pub struct Aggregator<B: Backend> {
    /// `[1, 2, 1, C]`: first-frame and other-frame camera tokens.
    pub camera_token: Param<Tensor<B, 4>>,
    /// `[1, 2, R, C]`.
    pub register_token: Param<Tensor<B, 4>>,
    pub patch_embed: Dino<B>,
    pub frame_blocks: Vec<Block<B>>,
    pub global_blocks: Vec<Block<B>>,
    pub aa_block_size: usize,
    pub rope_freq: f64,
    pub num_heads: usize,
}

pub struct AggregatorOut<B: Backend> {
    /// One `[B, S, P, 2C]` tensor per frame/global pair.
    pub tokens: Vec<Tensor<B, 4>>,
    pub patch_start_idx: usize,
    pub dino: DinoOut<B>,
}

impl AggregatorConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Aggregator<B> {
        let c = self.embed_dim;
        let block = || {
            BlockConfig::new(c, self.num_heads)
                .with_mlp_ratio(self.mlp_ratio)
                .with_init_values(Some(self.init_values))
                .with_norm_eps(1e-5)
                .with_qk_norm(self.qk_norm)
                .init(device)
        };
        Aggregator {
            camera_token: Param::from_tensor(Tensor::zeros([1, 2, 1, c], device)),
            register_token: Param::from_tensor(Tensor::zeros([1, 2, self.num_register_tokens, c], device)),
            patch_embed: self.dino.init(device),
            frame_blocks: (0..self.depth).map(|_| block()).collect(),
            global_blocks: (0..self.depth).map(|_| block()).collect(),
            aa_block_size: self.aa_block_size,
            rope_freq: self.rope_freq,
            num_heads: self.num_heads,
        }
    }
}

/// Per-sequence special token: index 0 for frame 0, index 1 for frames 1..S, as `[B·S, K, C]`.
fn first_and_rest<B: Backend>(t: Tensor<B, 4>, b: usize, s: usize) -> Tensor<B, 3> {
    let [_, _, k, c] = t.dims();
    let first = t.clone().narrow(1, 0, 1).expand([b, 1, k, c]);
    let parts = if s > 1 { vec![first, t.narrow(1, 1, 1).expand([b, s - 1, k, c])] } else { vec![first] };
    Tensor::cat(parts, 1).reshape([b * s, k, c])
}

impl<B: Backend> Aggregator<B> {
    /// images: `[B, S, 3, H, W]` RGB in [0, 1].
    pub fn forward(&self, images: Tensor<B, 5>) -> AggregatorOut<B> {
        self.forward_with(images, &mut crate::nn::staged::Plain)
    }

    /// [`Aggregator::forward`] with every DINO, frame and global block run by `blocks`.
    pub fn forward_with(
        &self,
        images: Tensor<B, 5>,
        blocks: &mut dyn crate::nn::staged::Runner<B>,
    ) -> AggregatorOut<B> {
        let [b, s, _, hh, ww] = images.dims();
        let dev = images.device();
        let dt = images.dtype();
        // One scalar per (frame, channel) plane, `[B·S·3, 1]` against the images' `[B·S·3, H·W]`:
        // Flex's broadcast fast path takes per-row scalars; `[1, 1, 3, 1, 1]` against
        // `[B, S, 3, H, W]` walked the pixels one by one (7.5 ms of a tiny forward's ~125).
        let per_plane = |v: [f32; 3]| {
            let rows: Vec<f32> = (0..b * s).flat_map(|_| v).collect();
            crate::nn::cast_like(Tensor::<B, 1>::from_floats(rows.as_slice(), &dev).reshape([b * s * 3, 1]), dt)
        };
        let x = ((images.reshape([b * s * 3, hh * ww]) - per_plane(IMAGENET_MEAN)) / per_plane(IMAGENET_STD))
            .reshape([b * s, 3, hh, ww]);
        let dino = self.patch_embed.forward_with(x, blocks);
        let patches = dino.x_norm_patchtokens.clone();
        let [_, hw, c] = patches.dims();
        let r = self.register_token.dims()[2];
        let tokens = Tensor::cat(
            vec![
                first_and_rest(self.camera_token.val(), b, s),
                first_and_rest(self.register_token.val(), b, s),
                patches,
            ],
            1,
        );
        let p = 1 + r + hw;
        let (h, w) = (hh / self.patch_embed.patch_size, ww / self.patch_embed.patch_size);
        let mut frame_pos = vec![(0usize, 0usize); 1 + r];
        frame_pos.extend((0..h).flat_map(|y| (0..w).map(move |x| (y + 1, x + 1))));
        let hd = c / self.num_heads;
        // Tables repeated over the heads (not broadcast): a same-shape multiply is Flex's fast path.
        let per_head = |(c, s): (Tensor<B, 4>, Tensor<B, 4>)| {
            (
                crate::nn::cast_like(c.repeat_dim(1, self.num_heads), dt),
                crate::nn::cast_like(s.repeat_dim(1, self.num_heads), dt),
            )
        };
        let rope_frame = per_head(rope2d_tables::<B>(&vec![frame_pos.clone(); b * s], hd, self.rope_freq, &dev));
        let global_pos: Vec<(usize, usize)> = (0..s).flat_map(|_| frame_pos.iter().copied()).collect();
        let rope_global = per_head(rope2d_tables::<B>(&vec![global_pos; b], hd, self.rope_freq, &dev));
        let mut x = tokens;
        let mut out = vec![];
        let (mut fi, mut gi) = (0, 0);
        let k = self.aa_block_size;
        while fi < self.frame_blocks.len() {
            let mut frame_outs = vec![];
            let mut xf = x.reshape([b * s, p, c]);
            for blk in &self.frame_blocks[fi..fi + k] {
                xf = blocks.block(blk, xf, Some(&rope_frame));
                frame_outs.push(xf.clone());
            }
            fi += k;
            let mut global_outs = vec![];
            let mut xg = xf.reshape([b, s * p, c]);
            for blk in &self.global_blocks[gi..gi + k] {
                xg = blocks.block(blk, xg, Some(&rope_global));
                global_outs.push(xg.clone());
            }
            gi += k;
            for (f, g) in frame_outs.into_iter().zip(global_outs) {
                out.push(Tensor::cat(vec![f.reshape([b, s, p, c]), g.reshape([b, s, p, c])], 3));
            }
            x = xg.reshape([b * s, p, c]);
        }
        AggregatorOut { tokens: out, patch_start_idx: 1 + r, dino }
    }
}
