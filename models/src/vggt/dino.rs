//! DINOv2 with register tokens (`aggregator.patch_embed`): conv patchify, cls token, learned
//! position embedding, registers inserted after cls (without position), blocks, final norm.
//! The aggregator uses `x_norm_patchtokens`.

use super::config::DinoConfig;
use crate::nn::{Block, BlockConfig};
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig};
use burn::prelude::*;

#[derive(Module, Debug)]
pub struct PatchEmbed<B: Backend> {
    pub proj: Conv2d<B>,
}

#[derive(Module, Debug)]
pub struct Dino<B: Backend> {
    pub cls_token: Param<Tensor<B, 3>>,
    pub pos_embed: Param<Tensor<B, 3>>,
    pub register_tokens: Param<Tensor<B, 3>>,
    /// Unused at inference (masked-token pretraining), kept so the checkpoint loads fully.
    pub mask_token: Param<Tensor<B, 2>>,
    pub patch_embed: PatchEmbed<B>,
    pub blocks: Vec<Block<B>>,
    pub norm: LayerNorm<B>,
    /// `norm`'s epsilon (burn keeps LayerNorm's private; the host norm needs it).
    pub norm_eps: f64,
    pub patch_size: usize,
    pub num_register_tokens: usize,
}

/// Intermediate results the parity tests compare.
pub struct DinoOut<B: Backend> {
    /// Tokens before the final norm `[N, 1 + R + hw, C]`.
    pub x_prenorm: Tensor<B, 3>,
    /// `norm(x)[:, 1 + R:]`, `[N, hw, C]`.
    pub x_norm_patchtokens: Tensor<B, 3>,
}

impl DinoConfig {
    pub fn init<B: Backend>(&self, device: &B::Device) -> Dino<B> {
        let grid = self.img_size / self.patch_size;
        let c = self.embed_dim;
        let zeros3 = |a, b| Param::from_tensor(Tensor::zeros([1, a, b], device));
        Dino {
            cls_token: zeros3(1, c),
            pos_embed: zeros3(1 + grid * grid, c),
            register_tokens: zeros3(self.num_register_tokens, c),
            mask_token: Param::from_tensor(Tensor::zeros([1, c], device)),
            patch_embed: PatchEmbed {
                proj: Conv2dConfig::new([3, c], [self.patch_size, self.patch_size])
                    .with_stride([self.patch_size, self.patch_size])
                    .init(device),
            },
            blocks: (0..self.depth)
                .map(|_| {
                    BlockConfig::new(c, self.num_heads)
                        .with_mlp_ratio(self.mlp_ratio)
                        .with_init_values(Some(self.init_values))
                        .with_norm_eps(self.norm_eps)
                        .init(device)
                })
                .collect(),
            norm: LayerNormConfig::new(c).with_epsilon(self.norm_eps).init(device),
            norm_eps: self.norm_eps,
            patch_size: self.patch_size,
            num_register_tokens: self.num_register_tokens,
        }
    }
}

impl<B: Backend> Dino<B> {
    /// The position embedding for an `h`×`w` patch grid `[1, 1 + h·w, C]`: the learned square
    /// grid as is when it matches, else resized with PyTorch's antialiased bicubic
    /// (`interpolate_offset = 0`, explicit output size), as DINOv2 does.
    pub fn pos_embed_for(&self, h: usize, w: usize) -> Tensor<B, 3> {
        let pe = self.pos_embed.val();
        let [_, n, c] = pe.dims();
        let g = ((n - 1) as f64).sqrt().round() as usize;
        if h == g && w == g {
            return pe;
        }
        let cls = pe.clone().narrow(1, 0, 1);
        let grid = pe.narrow(1, 1, g * g).reshape([1, g, g, c]).permute([0, 3, 1, 2]);
        let resized = crate::nn::resize::bicubic_aa(grid, h, w).permute([0, 2, 3, 1]).reshape([1, h * w, c]);
        Tensor::cat(vec![cls, resized], 1)
    }

    /// images: `[N, 3, H, W]`, already normalised.
    pub fn forward(&self, images: Tensor<B, 4>) -> DinoOut<B> {
        self.forward_with(images, &mut crate::nn::staged::Plain)
    }

    /// [`Dino::forward`] with the blocks run by `blocks` (plainly or staged for checkpointing).
    pub fn forward_with(&self, images: Tensor<B, 4>, blocks: &mut dyn crate::nn::staged::Runner<B>) -> DinoOut<B> {
        let [n, _, hh, ww] = images.dims();
        let (h, w) = (hh / self.patch_size, ww / self.patch_size);
        let x = crate::nn::fast::conv2d(&self.patch_embed.proj, images);
        let c = x.dims()[1];
        let x = x.reshape([n, c, h * w]).swap_dims(1, 2);
        let cls = self.cls_token.val().expand([n, 1, c]);
        let x = Tensor::cat(vec![cls, x], 1) + self.pos_embed_for(h, w);
        let regs = self.register_tokens.val().expand([n, self.num_register_tokens, c]);
        let mut x = Tensor::cat(vec![x.clone().narrow(1, 0, 1), regs, x.narrow(1, 1, h * w)], 1);
        for b in &self.blocks {
            x = blocks.block(b, x, None);
        }
        let normed = crate::nn::fast::layer_norm(&self.norm, self.norm_eps, x.clone());
        let start = 1 + self.num_register_tokens;
        DinoOut { x_prenorm: x, x_norm_patchtokens: normed.narrow(1, start, h * w) }
    }
}
