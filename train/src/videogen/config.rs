//! Schema of `configs/videogen/*.toml` (values of the authors' `action_depth_canny_cosmos2.yaml`
//! in the base file).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideogenConfig {
    pub run: crate::recon::config::RunSection,
    pub model: VideoModel,
    pub data: VideoData,
    pub conditions: Conditions,
    pub optim: VideoOptim,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoModel {
    /// `r2e2r_2b`, `ge_sim_2b` or `tiny`.
    pub preset: String,
    pub init: String,
    pub vae: String,
    pub views: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoData {
    pub roots: Vec<String>,
    pub sample_size: [usize; 2],
    pub chunk: usize,
    pub n_previous: usize,
    pub min_sep: usize,
    pub max_sep: usize,
    pub random_crop: bool,
    pub batch_size: usize,
    pub workers: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Conditions {
    pub depth: bool,
    pub canny: bool,
    pub traj: bool,
    pub rays: bool,
    pub depth_dropout: f64,
    pub canny_dropout: f64,
    pub all_dropout: f64,
    pub noise_to_first_frame: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoOptim {
    pub lr: f64,
    pub betas: [f64; 2],
    pub eps: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub clip_grad_norm: f64,
    pub bf16: bool,
}
