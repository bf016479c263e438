//! Loading a trained `train videogen` run for generation: a run folder, one of its checkpoints
//! (its EMA weights when kept), or the parts of a run compiled into a binary.

use super::codec::Codec;
use super::config::VideogenConfig;
use super::trainer::{EMA_FILE, codec, model_config, parse_prompt};
use crate::recon::checkpoint;
use crate::recon::trainer::TrainError;
use burn::prelude::*;
use models::videogen::model::{CosmosMvConfig, CosmosMvDit};
use std::path::Path;

/// A trained run loaded for generation: its config, the DiT, the codec and the prompt.
pub struct Trained<B: Backend> {
    pub cfg: VideogenConfig,
    pub model: CosmosMvConfig,
    pub dit: CosmosMvDit<B>,
    pub codec: Codec<B>,
    pub prompt: Tensor<B, 3>,
}

/// Load a `train videogen` run folder (`config.resolved.toml`, `prompt.safetensors`, and
/// `model.bpk` or its latest checkpoint), or a checkpoint folder inside one.
pub fn load_run<B: Backend>(run: &Path, device: &B::Device) -> Result<Trained<B>, TrainError> {
    // A checkpoint's EMA weights are what its run samples from.
    let of_checkpoint = |ck: &Path| if ck.join(EMA_FILE).is_file() { ck.join(EMA_FILE) } else { ck.join("model.bpk") };
    let (root, weights) = if run.join("state.json").is_file() {
        (run.parent().and_then(|p| p.parent()).map(Path::to_path_buf).unwrap_or_default(), of_checkpoint(run))
    } else if run.join("model.bpk").is_file() {
        (run.to_path_buf(), run.join("model.bpk"))
    } else {
        let ck = checkpoint::latest(run).ok_or_else(|| TrainError::Config(format!("{}: no model.bpk and no complete checkpoint (is this a `train videogen` run folder?)", run.display())))?;
        (run.to_path_buf(), of_checkpoint(&ck))
    };
    let cfg_path = root.join("config.resolved.toml");
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| data::DataError::io(&cfg_path, e))?;
    let pp = root.join("prompt.safetensors");
    let prompt = std::fs::read(&pp).map_err(|e| data::DataError::io(&pp, e))?;
    load_parts(RunParts { config: (&text, &cfg_path), prompt: (&prompt, &pp) }, device, |dit| Ok(models::vggt::import::load_burnpack(dit, &weights)?))
}

/// A run's config and prompt, each with the path that names it in errors.
pub struct RunParts<'a> {
    pub config: (&'a str, &'a Path),
    pub prompt: (&'a [u8], &'a Path),
}

/// A run from its parts; `weights` loads the DiT (from a file, or bytes in the binary).
pub fn load_parts<B: Backend>(p: RunParts<'_>, device: &B::Device, weights: impl FnOnce(&mut CosmosMvDit<B>) -> Result<(), TrainError>) -> Result<Trained<B>, TrainError> {
    let (text, cfg_path) = p.config;
    let cfg: VideogenConfig = crate::config::load_str(text, cfg_path).and_then(|l| l.parse()).map_err(|e| TrainError::Config(format!("{}: {e}", cfg_path.display())))?;
    let codec = codec::<B>(&cfg, device)?;
    let model = model_config(&cfg, codec.channels())?;
    let mut dit = model.init::<B>(device);
    weights(&mut dit)?;
    let (ps, pv) = parse_prompt(p.prompt.0, p.prompt.1, model.block.text_dim)?;
    let prompt = Tensor::<B, 1>::from_floats(pv.as_slice(), device).reshape([ps[0], ps[1], ps[2]]);
    Ok(Trained { cfg, model, dit, codec, prompt })
}
