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
    /// `r2e2r_2b`, `ge_sim_2b`, `tiny`, `tiny_pixel` or `json:<config.json>`.
    pub preset: String,
    /// Initial DiT weights (`.safetensors` with upstream names, or `.bpk`); "" = random init.
    pub init: String,
    /// Re-initialise a patch embedding of another input width found in `init` (GE-Sim → R2E).
    #[serde(default)]
    pub reinit_patch_embed: bool,
    /// Latent codec: `wan` (the VAE folder in `vae`) or `pixel` (RGB patches, no VAE).
    #[serde(default = "wan")]
    pub codec: String,
    /// Wan VAE folder (`config.json` + `diffusion_pytorch_model.safetensors`).
    pub vae: String,
    pub views: usize,
    /// The constant prompt embedding `(1, L, text_dim)` (safetensors, tensor `prompt`); "" = a
    /// seeded Gaussian constant of `prompt_tokens` tokens (the caption is constant anyway).
    #[serde(default)]
    pub prompt: String,
    #[serde(default = "eight")]
    pub prompt_tokens: usize,
    /// What the network's output means: `velocity` (released: ε − x0) or `x0` (the clean
    /// latents; the loss stays the velocity MSE, with v̂ = (x_t − x̂0)/max(t, 0.05)).
    #[serde(default)]
    pub prediction: Prediction,
}

/// The network's output parameterisation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// v = ε − x0, as the authors' Cosmos-Predict2 / GE-Sim models.
    #[default]
    Velocity,
    /// x0 directly. Deviation for small models: a velocity head must carry the input's noise
    /// through to its output (v = (x_t − x0)/t), which a network narrower than its patch
    /// (48 values per 4×4 RGB patch against 64 channels) cannot do; an x0 head need not
    /// (Li & He 2025, "Back to Basics: Let Denoising Generative Models Denoise").
    X0,
}

impl Prediction {
    /// The smallest t the velocity of an x0 prediction divides by in the loss.
    pub const T_MIN: f64 = 0.05;
}

fn wan() -> String {
    "wan".into()
}
fn eight() -> usize {
    8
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
}
