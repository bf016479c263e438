//! Schema of `configs/recon/*.toml`. Every weight and switch of the authors' recipe is a field;
//! values live in the TOML files, never in code, so a run is fully described by its resolved
//! file.

use super::data::AugConfig;
use super::loss::LossConfig;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReconConfig {
    pub run: crate::run::RunSection,
    pub model: ModelSection,
    pub data: DataSection,
    pub loss: LossConfig,
    pub optim: OptimSection,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// `vggt_1b`, `mid` or `tiny`.
    pub preset: String,
    /// Initial weights (`model.safetensors`, `model.pt`, `metric_vggt_cotrain.pth`, or our
    /// `.bpk`); empty = random init.
    pub init: String,
    pub frozen_backbone: bool,
    /// Gradient checkpointing of every block (`models::nn::staged`), as upstream trains; absent
    /// in configs resolved before it existed (off, as they ran).
    #[serde(default)]
    pub gradient_checkpointing: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// Metric-VGGT frame-folder roots, real variant (training).
    pub real: Vec<String>,
    /// Frame-folder roots, sim variant (training).
    pub sim: Vec<String>,
    /// Held-out roots for evaluation.
    pub eval_real: Vec<String>,
    pub eval_sim: Vec<String>,
    /// Samples evaluated per held-out set (evenly spaced over it).
    pub eval_samples: usize,
    /// Aspect (H/W) of the evaluation crops (released: 0.56 → 280×518).
    pub eval_aspect: f64,
    /// Fraction of real samples; negative = proportional to dataset sizes (the released mixing).
    pub real_ratio: f64,
    pub images_per_sample: usize,
    /// Samples per micro-batch.
    pub samples_per_batch: usize,
    /// Threads preparing batches ahead of the model.
    pub workers: usize,
    pub aug: AugConfig,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimSection {
    pub lr_backbone: f64,
    pub lr_heads: f64,
    /// Decoupled (AdamW) weight decay on every parameter, as `torch.optim.AdamW`.
    pub weight_decay: f64,
    pub betas: [f64; 2],
    pub eps: f64,
    /// Cosine annealing floor (both groups).
    pub min_lr: f64,
    pub warmup_steps: usize,
    /// Global-norm clip; 0 = off (released: off).
    pub clip_grad_norm: f64,
    /// bf16 forward/backward with f32 master weights (backends with bf16 kernels).
    pub bf16: bool,
}
