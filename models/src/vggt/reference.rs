//! Sizes from a reference `config.json` (the layout of the `vggt_*` parity fixtures, which
//! records the upstream constructor arguments of every module), so any fixture builds its model.

use super::{AggregatorConfig, CameraHeadConfig, DinoConfig, DptHeadConfig, VggtConfig};
use serde_json::Value;
use std::path::Path;

/// A missing or mistyped field: `file: key`.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {msg}")]
pub struct ConfigError {
    pub file: String,
    pub msg: String,
}

struct Reader<'a> {
    file: &'a str,
}

impl Reader<'_> {
    fn err(&self, msg: String) -> ConfigError {
        ConfigError { file: self.file.into(), msg }
    }
    fn get<'v>(&self, v: &'v Value, sec: &str, k: &str) -> Result<&'v Value, ConfigError> {
        v.get(sec).and_then(|s| s.get(k)).ok_or_else(|| self.err(format!("missing field `{sec}.{k}`")))
    }
    fn f(&self, v: &Value, sec: &str, k: &str) -> Result<f64, ConfigError> {
        self.get(v, sec, k)?.as_f64().ok_or_else(|| self.err(format!("`{sec}.{k}` is not a number")))
    }
    fn u(&self, v: &Value, sec: &str, k: &str) -> Result<usize, ConfigError> {
        self.get(v, sec, k)?
            .as_u64()
            .map(|x| x as usize)
            .ok_or_else(|| self.err(format!("`{sec}.{k}` is not a non-negative integer")))
    }
    fn b(&self, v: &Value, sec: &str, k: &str) -> Result<bool, ConfigError> {
        self.get(v, sec, k)?.as_bool().ok_or_else(|| self.err(format!("`{sec}.{k}` is not a boolean")))
    }
    fn s(&self, v: &Value, sec: &str, k: &str) -> Result<String, ConfigError> {
        self.get(v, sec, k)?
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| self.err(format!("`{sec}.{k}` is not a string")))
    }
    fn arr4(&self, v: &Value, sec: &str, k: &str) -> Result<[usize; 4], ConfigError> {
        let a: Option<Vec<usize>> =
            self.get(v, sec, k)?.as_array().and_then(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect());
        a.and_then(|a| a.try_into().ok()).ok_or_else(|| self.err(format!("`{sec}.{k}` is not a list of 4 integers")))
    }
}

impl VggtConfig {
    /// Build from a parsed reference `config.json`; `file` names it in errors. A head whose
    /// section is absent is disabled.
    pub fn from_reference_json(j: &Value, file: &str) -> Result<Self, ConfigError> {
        let r = Reader { file };
        let (a, d) = ("aggregator", "dino_patch_embed");
        let aggregator = AggregatorConfig {
            embed_dim: r.u(j, a, "embed_dim")?,
            depth: r.u(j, a, "depth")?,
            num_heads: r.u(j, a, "num_heads")?,
            mlp_ratio: r.f(j, a, "mlp_ratio")?,
            num_register_tokens: r.u(j, a, "num_register_tokens")?,
            qk_norm: r.b(j, a, "qk_norm")?,
            rope_freq: r.f(j, a, "rope_freq")?,
            init_values: r.f(j, a, "init_values")?,
            aa_block_size: r.u(j, a, "aa_block_size")?,
            dino: DinoConfig {
                img_size: r.u(j, d, "img_size")?,
                patch_size: r.u(j, d, "patch_size")?,
                embed_dim: r.u(j, d, "embed_dim")?,
                depth: r.u(j, d, "depth")?,
                num_heads: r.u(j, d, "num_heads")?,
                mlp_ratio: r.f(j, d, "mlp_ratio")?,
                num_register_tokens: r.u(j, d, "num_register_tokens")?,
                init_values: r.f(j, d, "init_values")?,
                norm_eps: 1e-6,
            },
        };
        let c = "camera_head";
        let camera_head = match j.get(c) {
            None => None,
            Some(_) => Some(CameraHeadConfig {
                dim_in: r.u(j, c, "dim_in")?,
                trunk_depth: r.u(j, c, "trunk_depth")?,
                num_heads: r.u(j, c, "num_heads")?,
                mlp_ratio: r.f(j, c, "mlp_ratio")?,
                init_values: r.f(j, c, "init_values")?,
                num_iterations: r.u(j, c, "num_iterations")?,
            }),
        };
        let dpt = |h: &str| -> Result<Option<DptHeadConfig>, ConfigError> {
            if j.get(h).is_none() {
                return Ok(None);
            }
            Ok(Some(DptHeadConfig {
                dim_in: r.u(j, h, "dim_in")?,
                patch_size: r.u(j, h, "patch_size")?,
                output_dim: r.u(j, h, "output_dim")?,
                activation: r.s(j, h, "activation")?,
                features: r.u(j, h, "features")?,
                out_channels: r.arr4(j, h, "out_channels")?,
                intermediate_layer_idx: r.arr4(j, h, "intermediate_layer_idx")?,
                head_features_2: r.u(j, h, "head_features_2")?,
            }))
        };
        Ok(VggtConfig { aggregator, camera_head, depth_head: dpt("depth_head")?, point_head: dpt("point_head")? })
    }

    /// Read `config.json` from a file.
    pub fn from_reference_file(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| ConfigError { file: file.clone(), msg: e.to_string() })?;
        let j: Value = serde_json::from_slice(&bytes)
            .map_err(|e| ConfigError { file: file.clone(), msg: format!("not JSON: {e}") })?;
        Self::from_reference_json(&j, &file)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_file_and_the_field() {
        let mut j: Value = serde_json::json!({"aggregator": {"embed_dim": 64}, "dino_patch_embed": {}});
        let e = VggtConfig::from_reference_json(&j, "x/config.json").unwrap_err().to_string();
        assert!(e.starts_with("x/config.json: ") && e.contains("`aggregator.depth`"), "{e}");
        j["aggregator"]["embed_dim"] = serde_json::json!("64");
        let e = VggtConfig::from_reference_json(&j, "c.json").unwrap_err().to_string();
        assert!(e.contains("`aggregator.embed_dim` is not a non-negative integer"), "{e}");
    }
}
