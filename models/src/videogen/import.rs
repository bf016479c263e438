//! Loading the authors' `diffusion_pytorch_model.safetensors`, GE-Sim's
//! `ge_sim_cosmos_v0.1.safetensors` or any diffusers-named checkpoint of the multi-view DiT.
//! Missing or unused keys are errors. The one known shape mismatch — a checkpoint whose patch
//! embedding has another number of input channels (GE-Sim's 26 + 1 against our 32 + 1) — is
//! allowed only with `Reinit::PatchEmbed`: that weight keeps its fresh initialisation and the
//! report says so (the CLI logs it); it is never done silently.

use super::model::{CosmosMvConfig, CosmosMvDit, keys};
use crate::import::{ImportError, load_safetensors_mapped};
use burn::prelude::*;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reinit {
    /// Every tensor must load with its shape.
    Strict,
    /// A patch embedding of another input width is re-initialised.
    PatchEmbed,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadReport {
    /// Parameters left at their initialisation, with the file's shape.
    pub reinitialised: Vec<(String, Vec<usize>)>,
}

const PATCH: &str = "patch_embed.proj.weight";

/// Shape of one tensor in a safetensors header.
fn header_shape(path: &Path, name: &str) -> Result<Option<Vec<usize>>, ImportError> {
    let err = |m: String| ImportError::Store { path: path.into(), msg: m };
    let mut f = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    use std::io::Read;
    let mut n = [0u8; 8];
    f.read_exact(&mut n).map_err(|e| err(format!("header: {e}")))?;
    let n = u64::from_le_bytes(n) as usize;
    if n > 100 << 20 {
        return Err(err(format!("header of {n} bytes")));
    }
    let mut h = vec![0u8; n];
    f.read_exact(&mut h).map_err(|e| err(format!("header: {e}")))?;
    let v: serde_json::Value = serde_json::from_slice(&h).map_err(|e| err(format!("header: {e}")))?;
    Ok(v.get(name)
        .and_then(|t| t["shape"].as_array())
        .map(|s| s.iter().filter_map(|d| d.as_u64().map(|d| d as usize)).collect()))
}

impl<B: Backend> CosmosMvDit<B> {
    pub fn load_checkpoint(
        &mut self,
        cfg: &CosmosMvConfig,
        path: &Path,
        policy: Reinit,
    ) -> Result<LoadReport, ImportError> {
        let ours = vec![cfg.embed.hidden, cfg.embed.patch_features()];
        let theirs = header_shape(path, PATCH)?;
        let mismatch = theirs.as_ref().is_some_and(|s| *s != ours);
        if !mismatch {
            load_safetensors_mapped(self, path, "", &keys(), &[])?;
            return Ok(LoadReport::default());
        }
        let theirs = theirs.expect("mismatch implies a shape");
        if policy == Reinit::Strict {
            return Err(ImportError::Store {
                path: path.into(),
                msg: format!(
                    "`{PATCH}` is {theirs:?} in the file, the model's is {ours:?} (another number of input \
                     channels; load with Reinit::PatchEmbed to re-initialise it)"
                ),
            });
        }
        // Everything but the patch embedding, through a path filter; then the only acceptable
        // leftovers are that one tensor on both sides.
        let err = |m: String| ImportError::Store { path: path.into(), msg: m };
        let mut remap = burn::store::KeyRemapper::new();
        for (from, to) in keys() {
            remap = remap.add_pattern(from, to).map_err(|e| err(e.to_string()))?;
        }
        let mut store = burn::store::SafetensorsStore::from_file(path)
            .with_from_adapter(burn::store::PyTorchToBurnAdapter)
            .allow_partial(true)
            .remap(remap)
            .with_regex(r"^(time_embed|view_embed|view_ada|transformer_blocks|norm_out|proj_out)");
        let r = burn::store::ModuleSnapshot::load_from(self, &mut store).map_err(|e| err(e.to_string()))?;
        if !r.errors.is_empty() {
            return Err(err(format!("{:?}", r.errors)));
        }
        let missing: Vec<String> = r.missing.iter().map(|(k, _)| k.clone()).filter(|k| k != PATCH).collect();
        if !missing.is_empty() {
            return Err(ImportError::Missing { path: path.into(), keys: missing });
        }
        let unused: Vec<String> = r.unused.iter().filter(|k| *k != PATCH).cloned().collect();
        if !unused.is_empty() {
            return Err(ImportError::Unused { path: path.into(), keys: unused });
        }
        Ok(LoadReport { reinitialised: vec![(PATCH.to_string(), theirs)] })
    }
}
