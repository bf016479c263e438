//! A trained video model as generation needs it: the `[model]` section of a `train videogen`
//! config (`VideoModel`, with its output head), the DiT configuration and the codec it implies,
//! the constant prompt file, and `RunSpec`, the part of a run's `config.resolved.toml` that
//! generation reads (the training side validates the whole file when it writes it).

use super::GenError;
use super::model::CosmosMvConfig;
use crate::vae::codec::Codec;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Condition channels: trajectory 3, rays 6, depth 3, Canny 3.
pub const COND_CHANNELS: usize = data::vgep::COND_CHANNELS;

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
    /// Training only: run the DiT's blocks untracked and recompute each in the backward
    /// (`models::videogen::checkpoint`), as the authors train (`gradient_checkpointing True`).
    /// Same gradients; memory of one block's activations instead of all of them.
    #[serde(default)]
    pub gradient_checkpointing: bool,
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
fn six() -> usize {
    6
}

/// What generation reads of a run's resolved config; other keys are ignored.
#[derive(Clone, Debug, Deserialize)]
pub struct RunSpec {
    pub model: VideoModel,
    pub data: DataSpec,
    pub conditions: ConditionSpec,
}

/// The sample geometry the model was trained on.
#[derive(Clone, Debug, Deserialize)]
pub struct DataSpec {
    /// Rows, columns.
    pub sample_size: [usize; 2],
    pub chunk: usize,
    pub n_previous: usize,
}

/// The conditions the model was trained with.
#[derive(Clone, Debug, Deserialize)]
pub struct ConditionSpec {
    pub depth: bool,
    pub canny: bool,
    pub traj: bool,
    pub rays: bool,
    #[serde(default = "six")]
    pub sample_steps: usize,
}

impl RunSpec {
    /// Parse `config.resolved.toml` text (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, GenError> {
        toml::from_str(text).map_err(|e| GenError::Config(format!("{}: {e}", path.display())))
    }
}

/// The DiT configuration of a `[model]` section (`n_previous` memory frames), checked against the
/// codec's latent channels.
pub fn model_config(model: &VideoModel, n_previous: usize, latent_channels: usize) -> Result<CosmosMvConfig, GenError> {
    let m = CosmosMvConfig::preset(&model.preset, model.views).map_err(GenError::Config)?;
    let mut m = m;
    let extra = model.prediction.reference_channels(latent_channels);
    if extra > 0 {
        if n_previous == 0 {
            return Err(GenError::Config(
                "model.prediction = \"residual\" needs data.n_previous ≥ 1 (its reference is a memory frame)".into(),
            ));
        }
        // The reference frame's channels are ours (no released checkpoint has them).
        m.embed.in_channels += extra;
    }
    let want = latent_channels + COND_CHANNELS + 1 + extra;
    if m.embed.in_channels != want || m.out_channels != latent_channels {
        return Err(GenError::Config(format!(
            "model.preset `{}` takes {} input / {} output channels; codec `{}` needs {want} (latent \
             {latent_channels} + 15 conditions + mask + {extra} reference) / {latent_channels}",
            model.preset, m.embed.in_channels, m.out_channels, model.codec
        )));
    }
    Ok(m)
}

/// The codec of a `[model]` section (`pixel`, or `wan` from the `model.vae` folder).
pub fn codec<B: Backend>(
    model: &VideoModel,
    sample_size: [usize; 2],
    device: &B::Device,
) -> Result<Codec<B>, GenError> {
    match model.codec.as_str() {
        "pixel" => Ok(Codec::Pixel),
        "wan" => {
            if model.vae.is_empty() {
                return Err(GenError::Config(
                    "model.codec = \"wan\" needs model.vae (the Cosmos-Predict2 `vae/` folder)".into(),
                ));
            }
            let (c, vae) = crate::vae::load_vae::<B>(Path::new(&model.vae), device)?;
            let tiling = (sample_size[0] > 256).then(crate::vae::Tiling::default);
            Ok(Codec::Wan { cfg: c, vae, tiling })
        }
        o => Err(GenError::Config(format!("model.codec `{o}` is not known (wan, pixel)"))),
    }
}

/// Read a prompt file (safetensors, f32 tensor `prompt` of shape `[1, L, text_dim]`).
pub fn read_prompt(path: &Path, text_dim: usize) -> Result<(Vec<usize>, Vec<f32>), GenError> {
    let bytes = std::fs::read(path).map_err(|e| data::DataError::io(path, e))?;
    parse_prompt(&bytes, path, text_dim)
}

/// [`read_prompt`] on the file's bytes (`path` names them in errors).
pub fn parse_prompt(bytes: &[u8], path: &Path, text_dim: usize) -> Result<(Vec<usize>, Vec<f32>), GenError> {
    let bad = |m: String| GenError::Data(data::DataError::invalid(path, m));
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
    let t = st.tensor("prompt").map_err(|e| bad(format!("tensor `prompt`: {e}")))?;
    let shape = t.shape().to_vec();
    if t.dtype() != safetensors::Dtype::F32 || shape.len() != 3 || shape[0] != 1 || shape[2] != text_dim {
        return Err(bad(format!("tensor `prompt` must be f32 [1, L, {text_dim}], found {:?} {shape:?}", t.dtype())));
    }
    let v: Vec<f32> = t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(bad("tensor `prompt` holds NaN or infinite values".into()));
    }
    Ok((shape, v))
}

/// Write the prompt beside the checkpoints (inference reads it from the run folder).
pub fn write_prompt(path: &Path, shape: &[usize], v: &[f32]) -> Result<(), GenError> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.to_vec(), &bytes)
        .map_err(|e| GenError::Config(e.to_string()))?;
    let out = safetensors::serialize(vec![("prompt".to_string(), view)], None)
        .map_err(|e| GenError::Config(e.to_string()))?;
    data::atomic::write_bytes(path, &out)?;
    Ok(())
}
