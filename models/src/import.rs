//! Weight import and export shared by every network (VGGT, the video DiT, the VAE): upstream
//! safetensors / PyTorch pickles with the upstream `state_dict` names through burn-store, and
//! burn's own `.bpk`. Missing or unused keys outside an explicit allow-list are an error that
//! lists them; files are written under a temporary name and renamed when complete.

use burn::prelude::*;
use burn::store::{BurnToPyTorchAdapter, BurnpackStore, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{}: {msg}", path.display())]
    Store { path: PathBuf, msg: String },
    #[error("{}: {} parameter(s) missing from the file: {}", path.display(), keys.len(), keys.join(", "))]
    Missing { path: PathBuf, keys: Vec<String> },
    #[error("{}: {} key(s) in the file are not used by the model: {}", path.display(), keys.len(), keys.join(", "))]
    Unused { path: PathBuf, keys: Vec<String> },
}

/// burn-store reports a norm's `weight`/`bias` as unused even when the adapter applied them as
/// `gamma`/`beta`; those are not real leftovers.
fn really_unused(unused: &[String], applied: &[String]) -> Vec<String> {
    unused
        .iter()
        .filter(|k| {
            let alt = k
                .strip_suffix(".weight")
                .map(|p| format!("{p}.gamma"))
                .or_else(|| k.strip_suffix(".bias").map(|p| format!("{p}.beta")));
            !alt.is_some_and(|a| applied.contains(&a))
        })
        .cloned()
        .collect()
}

fn check_result(path: &Path, r: burn::store::ApplyResult, allow_unused: &[&str]) -> Result<(), ImportError> {
    if !r.errors.is_empty() {
        return Err(ImportError::Store { path: path.into(), msg: format!("{:?}", r.errors) });
    }
    if !r.missing.is_empty() {
        return Err(ImportError::Missing {
            path: path.into(),
            keys: r.missing.iter().map(|(k, _)| k.clone()).collect(),
        });
    }
    let unused: Vec<String> = really_unused(&r.unused, &r.applied)
        .into_iter()
        .filter(|k| !allow_unused.iter().any(|a| k.starts_with(a)))
        .collect();
    if !unused.is_empty() {
        return Err(ImportError::Unused { path: path.into(), keys: unused });
    }
    Ok(())
}

fn remapper(prefix: &str, keys: &[(&str, &str)]) -> Result<burn::store::KeyRemapper, String> {
    let mut r = burn::store::KeyRemapper::new();
    if !prefix.is_empty() {
        r = r.add_pattern(format!("^{}", regex_escape(prefix)), "").map_err(|e| e.to_string())?;
    }
    for (from, to) in keys {
        r = r.add_pattern(*from, *to).map_err(|e| e.to_string())?;
    }
    Ok(r)
}

/// Load the keys under `prefix` (e.g. `aggregator.`) of an upstream safetensors file into `module`,
/// renamed by the network's upstream → burn table `keys`. Keys outside `prefix` must start with
/// one of `allow_unused`.
pub fn load_safetensors_mapped<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    path: &Path,
    prefix: &str,
    keys: &[(&str, &str)],
    allow_unused: &[&str],
) -> Result<(), ImportError> {
    let err = |m: String| ImportError::Store { path: path.into(), msg: m };
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .allow_partial(true)
        .remap(remapper(prefix, keys).map_err(err)?);
    let r = module.load_from(&mut store).map_err(|e| err(e.to_string()))?;
    check_result(path, r, allow_unused)
}

/// Load a PyTorch pickle checkpoint: a plain state dict (`model.pt`) or a dict holding one under
/// `top_level_key` (the authors' `metric_vggt_cotrain.pth`: `model_state_dict`).
pub fn load_pytorch_mapped<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    path: &Path,
    top_level_key: Option<&str>,
    prefix: &str,
    keys: &[(&str, &str)],
    allow_unused: &[&str],
) -> Result<(), ImportError> {
    let err = |m: String| ImportError::Store { path: path.into(), msg: m };
    // Index renumbering would turn `output_conv2.2` into `output_conv2.1`: keep upstream indices.
    let mut store = burn_store::PytorchStore::from_file(path)
        .allow_partial(true)
        .map_indices_contiguous(false)
        .remap(remapper(prefix, keys).map_err(err)?);
    if let Some(k) = top_level_key {
        store = store.with_top_level_key(k);
    }
    let r = module.load_from(&mut store).map_err(|e| err(e.to_string()))?;
    check_result(path, r, allow_unused)
}

fn regex_escape(s: &str) -> String {
    s.chars().flat_map(|c| if "\\.+*?()|[]{}^$".contains(c) { vec!['\\', c] } else { vec![c] }).collect()
}

/// Write `module` as safetensors with upstream key names (burn → upstream table `keys`) and
/// PyTorch layouts (Linear weights `[out, in]`, norm `weight`/`bias`), so PyTorch users can
/// `load_state_dict` weights tuned here.
/// The file appears under its name only when complete.
pub fn export_safetensors_mapped<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &M,
    path: &Path,
    keys: &[(&str, &str)],
) -> Result<(), ImportError> {
    let tmp = temp_of(path);
    let mut store = SafetensorsStore::from_file(&tmp).with_to_adapter(BurnToPyTorchAdapter).overwrite(true);
    for (from, to) in keys {
        store = store.with_key_remapping(*from, *to);
    }
    let res = module.save_into(&mut store).map_err(|e| ImportError::Store { path: path.into(), msg: e.to_string() });
    match res {
        Ok(()) => std::fs::rename(&tmp, path).map_err(|e| ImportError::Store { path: path.into(), msg: e.to_string() }),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn temp_of(path: &Path) -> PathBuf {
    path.with_file_name(format!(
        ".{}.tmp{}",
        path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default(),
        std::process::id()
    ))
}

/// Write burn's native format (`.bpk`, our names, the dtype in memory) atomically: converted once,
/// it loads without adapters or remaps.
pub fn save_burnpack<B: Backend, M: Module<B> + ModuleSnapshot<B>>(module: &M, path: &Path) -> Result<(), ImportError> {
    let tmp = temp_of(path);
    let mut store = BurnpackStore::from_file(&tmp).overwrite(true).auto_extension(false);
    match module.save_into(&mut store) {
        Ok(()) => std::fs::rename(&tmp, path).map_err(|e| ImportError::Store { path: path.into(), msg: e.to_string() }),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(ImportError::Store { path: path.into(), msg: e.to_string() })
        }
    }
}

/// Load burnpack bytes compiled into the binary (`include_bytes!`); `label` names them in errors.
pub fn load_burnpack_static<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    data: &'static [u8],
    label: &Path,
) -> Result<(), ImportError> {
    // Copying (not zero-copy): bytes compiled in carry no alignment guarantee.
    let mut store = BurnpackStore::from_static(data).zero_copy(false).allow_partial(true);
    let r = module.load_from(&mut store).map_err(|e| ImportError::Store { path: label.into(), msg: e.to_string() })?;
    check_result(label, r, &[])
}

/// Load a `.bpk` written by `save_burnpack`; every parameter must be present and used.
pub fn load_burnpack<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    path: &Path,
) -> Result<(), ImportError> {
    let mut store = BurnpackStore::from_file(path).allow_partial(true).auto_extension(false);
    let r = module.load_from(&mut store).map_err(|e| ImportError::Store { path: path.into(), msg: e.to_string() })?;
    check_result(path, r, &[])
}
