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
    /// `r2e2r_2b`, `ge_sim_2b`, `tiny`, `tiny_pixel`, `small_pixel` or `json:<config.json>`.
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
    /// What the network's output means: `velocity` (released: ε − x0), `x0` (the clean latents;
    /// the loss is the x0 MSE) or `residual` (x0 − the first memory frame, which is also input).
    #[serde(default)]
    pub prediction: Prediction,
    /// The `residual` head's reference frame: `first` (the first memory frame) or `last` (the
    /// memory frame right before the future).
    #[serde(default)]
    pub reference: Reference,
    /// Training-only degradation of the `residual` reference: a per-(row, channel) gain and
    /// offset U(−a, a) and, for half of the rows, a 3×3 box blur, so the model learns to correct
    /// a generated (blurred, colour-shifted) reference instead of copying its errors (0 = off).
    #[serde(default)]
    pub reference_jitter: f64,
}

/// Which memory frame a `residual` head adds its output to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reference {
    /// In long generation always the episode's first generated frame: no compounding, but far
    /// from late chunks (moving wrist cameras see another scene by then).
    #[default]
    First,
    /// The frame right before the chunk: close to it in every view; with `reference_jitter` the
    /// model learns to correct what earlier chunks got wrong.
    Last,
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
    /// x0 as the first memory frame plus the network's output, with that frame's latents also
    /// concatenated to every frame's input channels (as Stable Video Diffusion concatenates its
    /// conditioning frame). Deviation for small models: copying the static scene is then free
    /// and the network learns only what moved (a 64-wide model trained for minutes otherwise
    /// never learns to copy the memory frame through attention: wrong colours everywhere).
    Residual,
}

impl Prediction {
    /// Extra input channels per latent channel: the reference frame of `Residual`.
    pub fn reference_channels(self, latent: usize) -> usize {
        if self == Prediction::Residual { latent } else { 0 }
    }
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
    /// Cosine decay after the warm-up down to this LR at `run.steps`; absent = constant (released).
    #[serde(default)]
    pub min_lr: Option<f64>,
    /// Decay of the exponential moving average of the weights that validation, `model.bpk` and
    /// generation use (0 = off, released). The decay ramps as min(decay, (1 + t)/(10 + t)).
    #[serde(default)]
    pub ema_decay: f64,
}
