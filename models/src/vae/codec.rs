//! The latent codec: the Wan 2.1 VAE (memory frames encoded one by one, the future chunk as one
//! causal clip of 1 + 4k frames → 1 + k latents; latents normalised by the VAE's mean/std), or
//! `pixel`: the "latent" is the RGB frame itself (no temporal or spatial compression), for CPU
//! runs.

use super::{Tiling, WanVae, WanVaeConfig};
use burn::prelude::*;

// One codec per run: the size difference of the variants costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum Codec<B: Backend> {
    Pixel,
    Wan { cfg: WanVaeConfig, vae: WanVae<B>, tiling: Option<Tiling> },
}

impl<B: Backend> Codec<B> {
    pub fn channels(&self) -> usize {
        match self {
            Codec::Pixel => 3,
            Codec::Wan { cfg, .. } => cfg.z_dim,
        }
    }
    /// Latent frames of a future chunk of `n` frames.
    pub fn latent_frames(&self, n: usize) -> usize {
        match self {
            Codec::Pixel => n,
            Codec::Wan { cfg, .. } => cfg.latent_frames(n),
        }
    }
    pub fn spatial_factor(&self) -> usize {
        match self {
            Codec::Pixel => 1,
            Codec::Wan { cfg, .. } => cfg.spatial_factor(),
        }
    }

    fn encode_clip(&self, x: Tensor<B, 5>, sample: bool) -> Tensor<B, 5> {
        match self {
            Codec::Pixel => x,
            Codec::Wan { cfg, vae, tiling } => {
                let m = match tiling {
                    Some(t) => vae.encode_moments_tiled(x, *t),
                    None => vae.encode_moments(x),
                };
                let z = cfg.z_dim;
                let mean = m.clone().narrow(1, 0, z);
                let z = if sample {
                    let logvar = m.narrow(1, z, z).clamp(-30.0, 20.0);
                    let eps = mean.random_like(burn::tensor::Distribution::Normal(0.0, 1.0));
                    mean + (logvar * 0.5).exp() * eps
                } else {
                    mean
                };
                vae.normalize(cfg, z)
            }
        }
    }

    /// `video` `[BV, 3, n_mem + F, H, W]` in [−1, 1] → latents `[BV, C, n_mem + F', h, w]`;
    /// `sample` draws from the posterior (training) instead of taking its mean.
    pub fn encode(&self, video: Tensor<B, 5>, n_mem: usize, sample: bool) -> Tensor<B, 5> {
        let t = video.dims()[2];
        let mut parts: Vec<Tensor<B, 5>> =
            (0..n_mem).map(|f| self.encode_clip(video.clone().narrow(2, f, 1), sample)).collect();
        if t > n_mem {
            parts.push(self.encode_clip(video.narrow(2, n_mem, t - n_mem), sample));
        }
        Tensor::cat(parts, 2)
    }

    /// Latents of a future chunk → frames in [−1, 1] (clamped).
    pub fn decode(&self, z: Tensor<B, 5>) -> Tensor<B, 5> {
        match self {
            Codec::Pixel => z.clamp(-1.0, 1.0),
            Codec::Wan { cfg, vae, tiling } => {
                let z = vae.denormalize(cfg, z);
                match tiling {
                    Some(t) => vae.decode_tiled(z, *t).clamp(-1.0, 1.0),
                    None => vae.decode(z),
                }
            }
        }
    }
}
