//! The VAE's configuration from a diffusers `vae/config.json` and the weights beside it
//! (`diffusion_pytorch_model.safetensors`), strictly (missing or unused keys are errors).

use super::{KEYS, WanVae, WanVaeConfig};
use crate::import::ImportError;
use burn::prelude::*;
use std::path::Path;

impl WanVaeConfig {
    /// Wan 2.1 as Cosmos-Predict2 ships it (`AutoencoderKLWan` defaults).
    pub fn wan_2_1() -> Self {
        WanVaeConfig {
            base_dim: 96,
            z_dim: 16,
            dim_mult: vec![1, 2, 4, 4],
            num_res_blocks: 2,
            temperal_downsample: vec![false, true, true],
            latents_mean: vec![
                -0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508, 0.4134, -0.0715, 0.5517, -0.3632,
                -0.1922, -0.9497, 0.2503, -0.2921,
            ],
            latents_std: vec![
                2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743, 3.2687, 2.1526, 2.8652, 1.5579, 1.6382,
                1.1253, 2.8251, 1.916,
            ],
        }
    }

    /// Read a diffusers `config.json` (fields `base_dim`, `z_dim`, `dim_mult`, `num_res_blocks`,
    /// `temperal_downsample`, `latents_mean`, `latents_std`).
    pub fn from_diffusers_json(path: &Path) -> Result<Self, ImportError> {
        let bad = |msg: String| ImportError::Store { path: path.into(), msg };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let c: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let u = |k: &str| c[k].as_u64().map(|v| v as usize).ok_or_else(|| bad(format!("missing field `{k}`")));
        let arr = |k: &str| c[k].as_array().ok_or_else(|| bad(format!("missing field `{k}`")));
        let cfg = WanVaeConfig {
            base_dim: u("base_dim")?,
            z_dim: u("z_dim")?,
            dim_mult: arr("dim_mult")?.iter().filter_map(|v| v.as_u64().map(|x| x as usize)).collect(),
            num_res_blocks: u("num_res_blocks")?,
            temperal_downsample: arr("temperal_downsample")?.iter().filter_map(|v| v.as_bool()).collect(),
            latents_mean: arr("latents_mean")?.iter().filter_map(|v| v.as_f64().map(|x| x as f32)).collect(),
            latents_std: arr("latents_std")?.iter().filter_map(|v| v.as_f64().map(|x| x as f32)).collect(),
        };
        if cfg.latents_mean.len() != cfg.z_dim
            || cfg.latents_std.len() != cfg.z_dim
            || cfg.temperal_downsample.len() + 1 != cfg.dim_mult.len()
        {
            return Err(bad(
                "latents_mean/latents_std must have z_dim entries and temperal_downsample one fewer than dim_mult"
                    .into(),
            ));
        }
        Ok(cfg)
    }

    /// Temporal compression: latent frames of a clip of `n` frames (1 + (n − 1)/4 for Wan).
    pub fn latent_frames(&self, n: usize) -> usize {
        let f = 1usize << self.temperal_downsample.iter().filter(|t| **t).count();
        1 + n.saturating_sub(1) / f
    }

    /// Spatial compression factor (8 for Wan).
    pub fn spatial_factor(&self) -> usize {
        1 << (self.dim_mult.len() - 1)
    }
}

/// Load a VAE folder (`config.json` + `diffusion_pytorch_model.safetensors`), or a
/// `.safetensors` file with a `config.json` beside it.
pub fn load_vae<B: Backend>(path: &Path, device: &B::Device) -> Result<(WanVaeConfig, WanVae<B>), ImportError> {
    let (cfg_path, weights) = if path.is_dir() {
        let w = ["diffusion_pytorch_model.safetensors", "weights.safetensors"]
            .iter()
            .map(|f| path.join(f))
            .find(|p| p.exists())
            .unwrap_or_else(|| path.join("diffusion_pytorch_model.safetensors"));
        (path.join("config.json"), w)
    } else {
        (path.with_file_name("config.json"), path.to_path_buf())
    };
    let cfg = WanVaeConfig::from_diffusers_json(&cfg_path)?;
    let mut vae = cfg.init::<B>(device);
    crate::import::load_safetensors_mapped(&mut vae, &weights, "", KEYS, &[])?;
    Ok((cfg, vae))
}
