//! Schema of `configs/videogen/*.toml` (values of the authors' `action_depth_canny_cosmos2.yaml`
//! in the base file).

pub use models::videogen::spec::{Prediction, Reference, VideoModel};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideogenConfig {
    pub run: crate::run::RunSection,
    pub model: VideoModel,
    pub data: VideoData,
    pub conditions: Conditions,
    pub optim: VideoOptim,
}

fn truth() -> String {
    "truth".into()
}
fn jitter() -> f64 {
    0.3
}
fn six() -> usize {
    6
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoData {
    /// AgiBot-World roots (raw-release layout; synthetic worlds included).
    pub roots: Vec<String>,
    /// Depth: `truth` / `noisy` (synthetic ground truth) or an `infer annotate` output root.
    #[serde(default = "truth")]
    pub depth: String,
    /// The last `val_episodes` episodes (sorted by task, episode) are held out for validation.
    #[serde(default)]
    pub val_episodes: usize,
    /// Decode every colour frame once and keep them in memory (small synthetic sets).
    #[serde(default)]
    pub cache_frames: bool,
    pub sample_size: [usize; 2],
    /// Frames spanned by a sample's window before stride (`sample_n_frames`, 360 released).
    #[serde(default = "n360")]
    pub sample_n_frames: usize,
    pub chunk: usize,
    pub n_previous: usize,
    pub min_sep: usize,
    pub max_sep: usize,
    pub random_crop: bool,
    pub batch_size: usize,
    pub workers: usize,
    /// Probability of the colour jitter (0.3, 0.3, 0.3, 0.1), one draw per sample.
    #[serde(default = "jitter")]
    pub colour_jitter: f64,
}

fn n360() -> usize {
    360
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
    #[serde(default)]
    pub traj_dropout: f64,
    #[serde(default)]
    pub rays_dropout: f64,
    /// Draw the dropout per sample instead of once per batch (released).
    #[serde(default)]
    pub per_sample_dropout: bool,
    pub noise_to_first_frame: f64,
    /// Euler steps of the validation samples.
    #[serde(default = "six")]
    pub sample_steps: usize,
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
    /// Cosine decay after the warm-up down to this LR at `run.steps`; absent = constant (released).
    #[serde(default)]
    pub min_lr: Option<f64>,
    /// Decay of the exponential moving average of the weights that validation, `model.bpk` and
    /// generation use (0 = off, released). The decay ramps as min(decay, (1 + t)/(10 + t)).
    #[serde(default)]
    pub ema_decay: f64,
}
