//! VGGT's upstream ↔ burn key tables and its loaders over the shared `crate::import`.

use crate::import::{ImportError, export_safetensors_mapped, load_pytorch_mapped, load_safetensors_mapped};
use burn::prelude::*;
use burn::store::ModuleSnapshot;
use std::path::Path;

/// Upstream → burn names, applied after the prefix is stripped. `nn.Sequential(SiLU, Linear)`
/// keeps its Linear at index 1; ours is the (snake-case) field itself.
pub const KEYS: &[(&str, &str)] = &[
    (r"poseLN_modulation\.1\.", "pose_ln_modulation."),
    // DPT: `resize_layers.{0,1,3}` (2 is an Identity) and `output_conv2.{0,2}` (1 is a ReLU).
    (r"resize_layers\.([013])\.", "resize_layers.l$1."),
    (r"output_conv2\.([02])\.", "output_conv2_$1."),
    (r"resConfUnit([12])\.", "res_conf_unit$1."),
];

/// Burn → upstream names for export (the reverse of `KEYS`).
pub const EXPORT_KEYS: &[(&str, &str)] = &[
    (r"pose_ln_modulation\.", "poseLN_modulation.1."),
    (r"resize_layers\.l([013])\.", "resize_layers.$1."),
    (r"output_conv2_([02])\.", "output_conv2.$1."),
    (r"res_conf_unit([12])\.", "resConfUnit$1."),
];

/// Load the keys under `prefix` (e.g. `aggregator.`) of an upstream VGGT safetensors file.
/// Keys outside `prefix` must start with one of `allow_unused`.
pub fn load_safetensors<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    path: &Path,
    prefix: &str,
    allow_unused: &[&str],
) -> Result<(), ImportError> {
    load_safetensors_mapped(module, path, prefix, KEYS, allow_unused)
}

/// Load a PyTorch pickle checkpoint: a plain state dict (`model.pt`) or a dict holding one under
/// `top_level_key` (the authors' `metric_vggt_cotrain.pth`: `model_state_dict`).
pub fn load_pytorch<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &mut M,
    path: &Path,
    top_level_key: Option<&str>,
    prefix: &str,
    allow_unused: &[&str],
) -> Result<(), ImportError> {
    load_pytorch_mapped(module, path, top_level_key, prefix, KEYS, allow_unused)
}

/// Write VGGT weights as safetensors with the upstream names and PyTorch layouts.
pub fn export_safetensors<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    module: &M,
    path: &Path,
) -> Result<(), ImportError> {
    export_safetensors_mapped(module, path, EXPORT_KEYS)
}
