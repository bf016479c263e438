//! Sizes of the VGGT modules; every size is a field so a fixture's `config.json` builds its model.

use burn::prelude::*;

/// The DINOv2 ViT used as the aggregator's patch embed (`vit_large` in VGGT-1B).
#[derive(Config, Debug, PartialEq)]
pub struct DinoConfig {
    pub img_size: usize,
    pub patch_size: usize,
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    pub num_register_tokens: usize,
    /// LayerScale init (1.0 in VGGT's DINO).
    pub init_values: f64,
    /// LayerNorm epsilon (1e-6 in DINO).
    pub norm_eps: f64,
}

/// The alternating frame/global attention aggregator.
#[derive(Config, Debug, PartialEq)]
pub struct AggregatorConfig {
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: f64,
    pub num_register_tokens: usize,
    pub qk_norm: bool,
    pub rope_freq: f64,
    pub init_values: f64,
    /// Blocks of one kind run in a row before switching (1 in VGGT-1B).
    pub aa_block_size: usize,
    pub dino: DinoConfig,
}

impl AggregatorConfig {
    /// VGGT-1B.
    pub fn vggt_1b() -> Self {
        AggregatorConfig {
            embed_dim: 1024,
            depth: 24,
            num_heads: 16,
            mlp_ratio: 4.0,
            num_register_tokens: 4,
            qk_norm: true,
            rope_freq: 100.0,
            init_values: 0.01,
            aa_block_size: 1,
            dino: DinoConfig {
                img_size: 518,
                patch_size: 14,
                embed_dim: 1024,
                depth: 24,
                num_heads: 16,
                mlp_ratio: 4.0,
                num_register_tokens: 4,
                init_values: 1.0,
                norm_eps: 1e-6,
            },
        }
    }

    /// A tiny model for tests (the size of the `vggt_A` fixture).
    pub fn tiny() -> Self {
        AggregatorConfig {
            embed_dim: 64,
            depth: 2,
            num_heads: 4,
            mlp_ratio: 4.0,
            num_register_tokens: 2,
            qk_norm: true,
            rope_freq: 100.0,
            init_values: 0.01,
            aa_block_size: 1,
            dino: DinoConfig {
                img_size: 56,
                patch_size: 14,
                embed_dim: 64,
                depth: 2,
                num_heads: 4,
                mlp_ratio: 4.0,
                num_register_tokens: 2,
                init_values: 1.0,
                norm_eps: 1e-6,
            },
        }
    }

    /// Tokens before the patches in each frame: camera + registers.
    pub fn patch_start_idx(&self) -> usize {
        1 + self.num_register_tokens
    }
}
