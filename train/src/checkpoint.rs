//! Run checkpoints: `<run>/checkpoints/step_<n>/` with `model.bpk` (burnpack), `optim.safetensors`
//! (AdamW moments keyed by parameter path, and the step) and `state.json` (step, seed, resolved
//! config, git revision). Each folder is assembled under a temporary name and renamed when
//! complete, so an interrupted write leaves no checkpoint behind; `latest` picks the highest
//! complete one. The data order depends only on (seed, step), so a resumed run continues with
//! exactly the batches the uninterrupted run would have drawn.

use crate::optim::{AdamW, Moments};
use burn::prelude::*;
use burn::store::ModuleSnapshot;
use burn::tensor::TensorData;
use burn::tensor::backend::AutodiffBackend;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {msg}")]
    Bad { path: PathBuf, msg: String },
    #[error(transparent)]
    Data(#[from] data::error::DataError),
    #[error(transparent)]
    Import(#[from] models::import::ImportError),
}

fn bad(path: &Path, msg: impl Into<String>) -> CheckpointError {
    CheckpointError::Bad { path: path.into(), msg: msg.into() }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct RunState {
    /// Optimizer steps completed.
    pub step: u64,
    pub seed: u64,
    pub git_revision: String,
    pub config: String,
    /// Processes of the run that wrote it (`dist`; 1 in checkpoints from before).
    #[serde(default = "one")]
    pub world_size: usize,
}

fn one() -> usize {
    1
}

/// The folder layout is the one generation reads (`models::videogen::load`).
pub use models::videogen::load::{latest_checkpoint as latest, step_dir};

fn save_moments<B: Backend>(
    state: &std::collections::BTreeMap<String, Moments<B>>,
    step: u64,
    path: &Path,
) -> Result<(), CheckpointError> {
    let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = vec![];
    for (name, m) in state {
        for (k, t) in [("m", &m.m), ("v", &m.v)] {
            let v: Vec<f32> =
                t.clone().into_data().convert::<f32>().into_vec().map_err(|e| bad(path, format!("{name}: {e:?}")))?;
            bufs.push((format!("{k}/{name}"), vec![v.len()], v.iter().flat_map(|x| x.to_le_bytes()).collect()));
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = bufs
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).expect("consistent view"),
            )
        })
        .collect();
    let meta: HashMap<String, String> = [("step".to_string(), step.to_string())].into();
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| bad(path, e.to_string()))?;
    data::atomic::write_bytes(path, &bytes)?;
    Ok(())
}

fn load_moments<B: Backend>(
    path: &Path,
    device: &B::Device,
) -> Result<(u64, std::collections::BTreeMap<String, Moments<B>>), CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, e.to_string()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(path, e.to_string()))?;
    let step = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("step"))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(path, "missing metadata field `step`"))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(path, e.to_string()))?;
    let mut out = std::collections::BTreeMap::new();
    let read = |name: &str| -> Result<Tensor<B, 1>, CheckpointError> {
        let t = st.tensor(name).map_err(|e| bad(path, format!("tensor `{name}`: {e}")))?;
        if t.dtype() != safetensors::Dtype::F32 || t.shape().len() != 1 {
            return Err(bad(path, format!("tensor `{name}`: expected a 1-D f32 tensor")));
        }
        let v: Vec<f32> = t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(Tensor::from_data(TensorData::new(v, [t.shape()[0]]), device))
    };
    for name in st.names() {
        if let Some(p) = name.strip_prefix("m/") {
            out.insert(p.to_string(), Moments { m: read(name)?, v: read(&format!("v/{p}"))? });
        }
    }
    Ok((step, out))
}

/// Write the checkpoint of `step` atomically (any network: Metric-VGGT, the video DiT); returns
/// its folder.
pub fn save<B: AutodiffBackend, M: Module<B> + ModuleSnapshot<B>>(
    run: &Path,
    model: &M,
    opt: &AdamW<B>,
    state: &RunState,
) -> Result<PathBuf, CheckpointError> {
    save_with(run, model, opt, state, |_| Ok(()))
}

/// [`save`] with more files written by `extra` into the folder before it is complete (e.g. the
/// EMA weights).
pub fn save_with<B: AutodiffBackend, M: Module<B> + ModuleSnapshot<B>>(
    run: &Path,
    model: &M,
    opt: &AdamW<B>,
    state: &RunState,
    extra: impl FnOnce(&Path) -> Result<(), CheckpointError>,
) -> Result<PathBuf, CheckpointError> {
    let dir = step_dir(run, state.step);
    data::atomic::build_dir(&dir, |tmp| {
        let io = |e: CheckpointError| data::error::DataError::Invalid { path: tmp.into(), msg: e.to_string() };
        extra(tmp).map_err(io)?;
        models::import::save_burnpack(model, &tmp.join("model.bpk")).map_err(|e| io(e.into()))?;
        save_moments(&opt.state, opt.step, &tmp.join("optim.safetensors")).map_err(io)?;
        data::atomic::write_json(&tmp.join("state.json"), state)
    })?;
    Ok(dir)
}

/// Load a checkpoint folder into `model` and `opt`; returns its state.
pub fn load<B: AutodiffBackend, M: Module<B> + ModuleSnapshot<B>>(
    dir: &Path,
    model: &mut M,
    opt: &mut AdamW<B>,
    device: &B::Device,
) -> Result<RunState, CheckpointError> {
    let state: RunState = data::atomic::read_json(&dir.join("state.json"))?;
    models::import::load_burnpack(model, &dir.join("model.bpk"))?;
    let p = dir.join("optim.safetensors");
    let (step, moments) = load_moments::<B::InnerBackend>(&p, device)?;
    if step != state.step {
        return Err(bad(&p, format!("optimizer step {step} but state.json says {}", state.step)));
    }
    opt.step = step;
    opt.state = moments;
    let w = crate::dist::world().size;
    if state.world_size != w {
        tracing::warn!(
            "{}: written by a run of {} process(es), resumed with WORLD_SIZE = {w}: each step draws the same \
             micro-batches, summed in another order, so the run continues as it would have up to rounding",
            dir.display(),
            state.world_size
        );
    }
    Ok(state)
}
