//! The whole VGGT: aggregator, camera head, depth head and point head (the track head is not
//! built; its checkpoint keys are an explicit allow-list entry of the importer).

use super::aggregator::{Aggregator, AggregatorOut};
use super::camera_head::{CameraHead, CameraHeadConfig};
use super::config::AggregatorConfig;
use super::dpt_head::{DptHead, DptHeadConfig};
use super::import::{load_pytorch, load_safetensors};
use crate::import::{ImportError, load_burnpack};
use burn::module::Module;
use burn::prelude::*;
use std::path::Path;

/// Checkpoint prefixes that this model does not build.
pub const ALLOWED_UNUSED: &[&str] = &["track_head."];

#[derive(Config, Debug, PartialEq)]
pub struct VggtConfig {
    pub aggregator: AggregatorConfig,
    pub camera_head: Option<CameraHeadConfig>,
    pub depth_head: Option<DptHeadConfig>,
    pub point_head: Option<DptHeadConfig>,
}

fn dpt(
    dim_in: usize,
    output_dim: usize,
    activation: &str,
    features: usize,
    out_channels: [usize; 4],
    idx: [usize; 4],
) -> DptHeadConfig {
    DptHeadConfig::new(dim_in, 14, output_dim, activation.into(), features, out_channels, idx)
}

impl VggtConfig {
    /// facebook/VGGT-1B.
    pub fn vggt_1b() -> Self {
        let c = 2 * 1024;
        VggtConfig {
            aggregator: AggregatorConfig::vggt_1b(),
            camera_head: Some(CameraHeadConfig {
                dim_in: c,
                trunk_depth: 4,
                num_heads: 16,
                mlp_ratio: 4.0,
                init_values: 0.01,
                num_iterations: 4,
            }),
            depth_head: Some(dpt(c, 2, "exp", 256, [256, 512, 1024, 1024], [4, 11, 17, 23])),
            point_head: Some(dpt(c, 4, "inv_log", 256, [256, 512, 1024, 1024], [4, 11, 17, 23])),
        }
    }
    /// The `vggt_A` fixture's sizes.
    pub fn tiny() -> Self {
        VggtConfig {
            aggregator: AggregatorConfig::tiny(),
            camera_head: Some(CameraHeadConfig {
                dim_in: 128,
                trunk_depth: 2,
                num_heads: 4,
                mlp_ratio: 4.0,
                init_values: 0.01,
                num_iterations: 4,
            }),
            depth_head: Some(dpt(128, 2, "exp", 16, [8, 16, 32, 32], [0, 0, 1, 1])),
            point_head: Some(dpt(128, 4, "inv_log", 16, [8, 16, 32, 32], [0, 0, 1, 1])),
        }
    }
    /// A mid-size model (embed 384, depth 12, 6 heads, DINO the same size) for benchmarks.
    pub fn mid() -> Self {
        use super::config::DinoConfig;
        let big = AggregatorConfig::vggt_1b();
        let c = 2 * 384;
        VggtConfig {
            aggregator: AggregatorConfig {
                embed_dim: 384,
                depth: 12,
                num_heads: 6,
                dino: DinoConfig { embed_dim: 384, depth: 12, num_heads: 6, ..big.dino.clone() },
                ..big
            },
            camera_head: Some(CameraHeadConfig {
                dim_in: c,
                trunk_depth: 4,
                num_heads: 6,
                mlp_ratio: 4.0,
                init_values: 0.01,
                num_iterations: 4,
            }),
            depth_head: Some(dpt(c, 2, "exp", 64, [48, 96, 192, 384], [2, 5, 8, 11])),
            point_head: Some(dpt(c, 4, "inv_log", 64, [48, 96, 192, 384], [2, 5, 8, 11])),
        }
    }
    /// A preset by name: `vggt_1b`, `mid` or `tiny`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "vggt_1b" => Some(Self::vggt_1b()),
            "mid" => Some(Self::mid()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }
    pub fn init<B: Backend>(&self, device: &B::Device) -> Vggt<B> {
        Vggt {
            aggregator: self.aggregator.init(device),
            camera_head: self.camera_head.as_ref().map(|c| c.init(device)),
            depth_head: self.depth_head.as_ref().map(|c| c.init(device)),
            point_head: self.point_head.as_ref().map(|c| c.init(device)),
        }
    }
}

#[derive(Module, Debug)]
pub struct Vggt<B: Backend> {
    pub aggregator: Aggregator<B>,
    pub camera_head: Option<CameraHead<B>>,
    pub depth_head: Option<DptHead<B>>,
    pub point_head: Option<DptHead<B>>,
}

pub struct VggtOutput<B: Backend> {
    /// Activated pose encoding after each refinement iteration `[B, S, 9]`; the last is the prediction.
    pub pose_enc_list: Vec<Tensor<B, 3>>,
    pub depth: Option<Tensor<B, 5>>,
    pub depth_conf: Option<Tensor<B, 4>>,
    pub world_points: Option<Tensor<B, 5>>,
    pub world_points_conf: Option<Tensor<B, 4>>,
    pub aggregated: AggregatorOut<B>,
}

struct Cast(burn::tensor::FloatDType);

impl<B: Backend> burn::module::ModuleMapper<B> for Cast {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<B, D>>,
    ) -> burn::module::Param<Tensor<B, D>> {
        let dt = self.0;
        param.map(|t| t.cast(dt))
    }
}

impl<B: Backend> Vggt<B> {
    /// Cast every float parameter (e.g. to bf16 after loading an f32 checkpoint).
    pub fn cast(self, dtype: burn::tensor::FloatDType) -> Self {
        self.map(&mut Cast(dtype))
    }

    /// images: `[B, S, 3, H, W]` RGB in [0, 1], H and W multiples of the patch size.
    pub fn forward(&self, images: Tensor<B, 5>) -> VggtOutput<B> {
        self.forward_with(images, &mut crate::nn::staged::Plain)
    }

    /// [`Vggt::forward`] with the aggregator's blocks run by `blocks`: with a
    /// [`crate::nn::staged::Staged`], call its `backward` after the loss's (gradient
    /// checkpointing, as upstream trains).
    pub fn forward_with(&self, images: Tensor<B, 5>, blocks: &mut dyn crate::nn::staged::Runner<B>) -> VggtOutput<B> {
        let [_, _, _, h, w] = images.dims();
        let agg = self.aggregator.forward_with(images, blocks);
        let pose_enc_list = self
            .camera_head
            .as_ref()
            .map(|c| c.forward(agg.tokens.last().expect("depth ≥ 1").clone()))
            .unwrap_or_default();
        let (depth, depth_conf) =
            self.depth_head.as_ref().map(|d| d.forward(&agg.tokens, h, w, agg.patch_start_idx)).unzip();
        let (world_points, world_points_conf) =
            self.point_head.as_ref().map(|d| d.forward(&agg.tokens, h, w, agg.patch_start_idx)).unzip();
        VggtOutput { pose_enc_list, depth, depth_conf, world_points, world_points_conf, aggregated: agg }
    }

    /// Load an upstream `model.safetensors` (facebook/VGGT-1B naming) or a fixture's weights.
    pub fn load_safetensors(&mut self, path: &Path) -> Result<(), ImportError> {
        load_safetensors(self, path, "", ALLOWED_UNUSED)
    }

    /// Load any checkpoint by its extension: `.safetensors` (upstream names); `.bpk` (ours, from
    /// `train convert`); `.pt`/`.pth`/`.bin` as a
    /// plain state dict (`model.pt`) or, failing that, one under `model_state_dict` (the
    /// authors' `metric_vggt_cotrain.pth`).
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<(), ImportError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("safetensors") => self.load_safetensors(path),
            Some("bpk") => load_burnpack(self, path),
            // On error the module may hold some of the file's tensors: load again or discard it.
            Some("pt" | "pth" | "bin") => match load_pytorch(self, path, None, "", ALLOWED_UNUSED) {
                Ok(()) => Ok(()),
                Err(first) => match load_pytorch(self, path, Some("model_state_dict"), "", ALLOWED_UNUSED) {
                    Ok(()) => Ok(()),
                    // No `model_state_dict` in the file: the plain reading's error is the one that explains.
                    Err(ImportError::Store { .. }) => Err(first),
                    Err(e) => Err(e),
                },
            },
            _ => Err(ImportError::Store {
                path: path.into(),
                msg: "unknown checkpoint type (expected .safetensors, .pt, .pth or .bin)".into(),
            }),
        }
    }
}
