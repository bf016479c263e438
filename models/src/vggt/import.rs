//! Loading upstream VGGT weights (safetensors with the upstream `state_dict` names) through
//! burn-store. Missing or unused keys outside an explicit allow-list are an error that lists them.

use burn::prelude::*;
use burn::store::{ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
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

/// Upstream → burn names, applied after the prefix is stripped. `nn.Sequential(SiLU, Linear)`
/// keeps its Linear at index 1; ours is the (snake-case) field itself.
pub const KEYS: &[(&str, &str)] = &[
    (r"poseLN_modulation\.1\.", "pose_ln_modulation."),
    // DPT: `resize_layers.{0,1,3}` (2 is an Identity) and `output_conv2.{0,2}` (1 is a ReLU).
    (r"resize_layers\.([013])\.", "resize_layers.l$1."),
    (r"output_conv2\.([02])\.", "output_conv2_$1."),
    (r"resConfUnit([12])\.", "res_conf_unit$1."),
];

/// burn-store reports a norm's `weight`/`bias` as unused even when the adapter applied them as
/// `gamma`/`beta`; those are not real leftovers.
fn really_unused(unused: &[String], applied: &[String]) -> Vec<String> {
    unused
        .iter()
        .filter(|k| {
            let alt = k.strip_suffix(".weight").map(|p| format!("{p}.gamma")).or_else(|| k.strip_suffix(".bias").map(|p| format!("{p}.beta")));
            !alt.is_some_and(|a| applied.contains(&a))
        })
        .cloned()
        .collect()
}

/// Load the keys under `prefix` (e.g. `aggregator.`) of an upstream safetensors file into `module`.
/// Keys outside `prefix` must start with one of `allow_unused`.
pub fn load_safetensors<B: Backend, M: Module<B> + ModuleSnapshot<B>>(module: &mut M, path: &Path, prefix: &str, allow_unused: &[&str]) -> Result<(), ImportError> {
    let err = |m: String| ImportError::Store { path: path.into(), msg: m };
    let mut store = SafetensorsStore::from_file(path).with_from_adapter(PyTorchToBurnAdapter).allow_partial(true);
    if !prefix.is_empty() {
        store = store.with_key_remapping(&format!("^{}", regex_escape(prefix)), "");
    }
    for (from, to) in KEYS {
        store = store.with_key_remapping(*from, *to);
    }
    let r = module.load_from(&mut store).map_err(|e| err(e.to_string()))?;
    if !r.errors.is_empty() {
        return Err(err(format!("{:?}", r.errors)));
    }
    if !r.missing.is_empty() {
        return Err(ImportError::Missing { path: path.into(), keys: r.missing.iter().map(|(k, _)| k.clone()).collect() });
    }
    let unused: Vec<String> = really_unused(&r.unused, &r.applied).into_iter().filter(|k| !allow_unused.iter().any(|a| k.starts_with(a))).collect();
    if !unused.is_empty() {
        return Err(ImportError::Unused { path: path.into(), keys: unused });
    }
    Ok(())
}

fn regex_escape(s: &str) -> String {
    s.chars().flat_map(|c| if "\\.+*?()|[]{}^$".contains(c) { vec!['\\', c] } else { vec![c] }).collect()
}
