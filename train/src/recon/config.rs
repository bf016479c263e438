//! Schema of `configs/recon/*.toml`. Every weight and switch of the authors' recipe is a field;
//! defaults live in `configs/recon/metric_vggt.toml`, never in code, so a run is fully described
//! by its resolved file.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReconConfig {
    pub run: RunSection,
    pub model: ModelSection,
    pub data: DataSection,
    pub loss: LossSection,
    pub optim: OptimSection,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    pub name: String,
    /// Parent folder of the run folders (`<out_dir>/<name>/`).
    pub out_dir: String,
    pub seed: u64,
    /// Optimizer steps.
    pub steps: usize,
    pub accum_steps: usize,
    pub eval_every: usize,
    pub log_every: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// `vggt_1b` or `tiny`.
    pub preset: String,
    /// Initial weights (`model.safetensors`, `model.pt`, `metric_vggt_cotrain.pth`, or ours); empty = random.
    pub init: String,
    pub frozen_backbone: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// Metric-VGGT frame-folder roots (real variant).
    pub real: Vec<String>,
    /// Frame-folder roots (sim variant).
    pub sim: Vec<String>,
    /// Fraction of real samples; negative = proportional to dataset sizes (the released mixing).
    pub real_ratio: f64,
    pub images_per_sample: usize,
    pub max_images_per_batch: usize,
    pub aspects: [f64; 2],
    pub scales: [f64; 2],
    pub base_width: usize,
    pub real_depth_max_m: f64,
    pub workers: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossSection {
    /// `hybrid` (the authors' metric loss) or `vggt` (upstream normalised multitask loss).
    pub kind: String,
    pub camera: f64,
    pub depth: f64,
    pub point: f64,
    pub gradient: f64,
    /// Per-frame camera weights for 3 frames (released: [0.2, 1, 1]).
    pub camera_frame_weights: Vec<f64>,
    pub conf_alpha: f64,
    pub conf_gamma: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimSection {
    pub lr_backbone: f64,
    pub lr_heads: f64,
    pub weight_decay: f64,
    pub betas: [f64; 2],
    pub eps: f64,
    pub min_lr: f64,
    pub warmup_steps: usize,
    /// Global-norm clip; 0 = off (released: off).
    pub clip_grad_norm: f64,
    pub bf16: bool,
}
