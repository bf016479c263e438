//! Loading a trained `train videogen` run for generation: a run folder, one of its checkpoints
//! (its EMA weights when kept), or the parts of a run compiled into a binary. The run-folder
//! layout (`checkpoints/step_<n>/` complete when `state.json` is in it, `model.bpk`, `ema.bpk`,
//! `prompt.safetensors`, `config.resolved.toml`) is written by `train` and read here.

use super::GenError;
use super::model::{CosmosMvConfig, CosmosMvDit};
use super::spec::{RunSpec, codec, model_config, parse_prompt};
use crate::vae::codec::Codec;
use burn::prelude::*;
use std::path::{Path, PathBuf};

/// The EMA weights in a checkpoint folder (what its run samples from).
pub const EMA_FILE: &str = "ema.bpk";

/// `<run>/checkpoints/step_<n>/`.
pub fn step_dir(run: &Path, step: u64) -> PathBuf {
    run.join("checkpoints").join(format!("step_{step:07}"))
}

/// The complete checkpoint (one with `state.json`) with the highest step, if any.
pub fn latest_checkpoint(run: &Path) -> Option<PathBuf> {
    let dir = run.join("checkpoints");
    let mut v: Vec<(u64, PathBuf)> = std::fs::read_dir(&dir)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n = name.strip_prefix("step_")?.parse::<u64>().ok()?;
            e.path().join("state.json").is_file().then(|| (n, e.path()))
        })
        .collect();
    v.sort();
    v.pop().map(|(_, p)| p)
}

/// A trained run loaded for generation: what it was trained on, the DiT, the codec, the prompt.
pub struct Trained<B: Backend> {
    pub spec: RunSpec,
    pub model: CosmosMvConfig,
    pub dit: CosmosMvDit<B>,
    pub codec: Codec<B>,
    pub prompt: Tensor<B, 3>,
}

/// Load a `train videogen` run folder (`config.resolved.toml`, `prompt.safetensors`, and
/// `model.bpk` or its latest checkpoint), or a checkpoint folder inside one.
pub fn load_run<B: Backend>(run: &Path, device: &B::Device) -> Result<Trained<B>, GenError> {
    let of_checkpoint = |ck: &Path| if ck.join(EMA_FILE).is_file() { ck.join(EMA_FILE) } else { ck.join("model.bpk") };
    let (root, weights) = if run.join("state.json").is_file() {
        (run.parent().and_then(|p| p.parent()).map(Path::to_path_buf).unwrap_or_default(), of_checkpoint(run))
    } else if run.join("model.bpk").is_file() {
        (run.to_path_buf(), run.join("model.bpk"))
    } else {
        let ck = latest_checkpoint(run).ok_or_else(|| {
            GenError::Config(format!(
                "{}: no model.bpk and no complete checkpoint (is this a `train videogen` run folder?)",
                run.display()
            ))
        })?;
        (run.to_path_buf(), of_checkpoint(&ck))
    };
    let cfg_path = root.join("config.resolved.toml");
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| data::DataError::io(&cfg_path, e))?;
    let pp = root.join("prompt.safetensors");
    let prompt = std::fs::read(&pp).map_err(|e| data::DataError::io(&pp, e))?;
    load_parts(RunParts { config: (&text, &cfg_path), prompt: (&prompt, &pp) }, device, |dit| {
        Ok(crate::import::load_burnpack(dit, &weights)?)
    })
}

/// A run's config and prompt, each with the path that names it in errors.
pub struct RunParts<'a> {
    pub config: (&'a str, &'a Path),
    pub prompt: (&'a [u8], &'a Path),
}

/// A run from its parts; `weights` loads the DiT (from a file, or bytes in the binary).
pub fn load_parts<B: Backend>(
    p: RunParts<'_>,
    device: &B::Device,
    weights: impl FnOnce(&mut CosmosMvDit<B>) -> Result<(), GenError>,
) -> Result<Trained<B>, GenError> {
    let (text, cfg_path) = p.config;
    let spec = RunSpec::parse(text, cfg_path)?;
    let codec = codec::<B>(&spec.model, spec.data.sample_size, device)?;
    let model = model_config(&spec.model, spec.data.n_previous, codec.channels())?;
    let mut dit = model.init::<B>(device);
    weights(&mut dit)?;
    let (ps, pv) = parse_prompt(p.prompt.0, p.prompt.1, model.block.text_dim)?;
    let prompt = Tensor::<B, 1>::from_floats(pv.as_slice(), device).reshape([ps[0], ps[1], ps[2]]);
    Ok(Trained { spec, model, dit, codec, prompt })
}
