//! `train convert`: checkpoints of Metric-VGGT (to .bpk or upstream-named safetensors) and of
//! the multi-view video DiT (to .bpk, with the GE-Sim patch-embedding re-initialisation on request).

use anyhow::{Context, Result, bail};
use std::path::Path;

pub fn convert(model: &str, preset: &str, from: &Path, to: &Path) -> Result<()> {
    use models::backend::{Inner, device};
    use models::vggt::{VggtConfig, import};
    anyhow::ensure!(model == "vggt", "--model must be `vggt` or `dit`, not `{model}`");
    let Some(cfg) = VggtConfig::preset(preset) else { bail!("--preset must be vggt_1b, mid or tiny, not `{preset}`") };
    let t0 = std::time::Instant::now();
    let mut m = cfg.init::<Inner>(&device::<Inner>());
    m.load_checkpoint(from).with_context(|| format!("loading {}", from.display()))?;
    tracing::info!("loaded {} in {:.1} s", from.display(), t0.elapsed().as_secs_f64());
    match to.extension().and_then(|e| e.to_str()) {
        Some("bpk") => models::import::save_burnpack(&m, to)?,
        Some("safetensors") => import::export_safetensors(&m, to)?,
        _ => bail!("--to must end in .bpk (burn) or .safetensors (upstream names)"),
    }
    tracing::info!("wrote {}", to.display());
    Ok(())
}

pub fn convert_dit(preset: &str, from: &Path, to: &Path, reinit: bool) -> Result<()> {
    use models::backend::{Inner, device};
    use models::videogen::import::Reinit;
    use models::videogen::model::CosmosMvConfig;
    let cfg = CosmosMvConfig::preset(preset, 3).map_err(|e| anyhow::anyhow!("--preset: {e}"))?;
    anyhow::ensure!(to.extension().and_then(|e| e.to_str()) == Some("bpk"), "--to must end in .bpk");
    let t0 = std::time::Instant::now();
    let mut m = cfg.init::<Inner>(&device::<Inner>());
    let rep = m
        .load_checkpoint(&cfg, from, if reinit { Reinit::PatchEmbed } else { Reinit::Strict })
        .with_context(|| format!("loading {}", from.display()))?;
    for (k, s) in &rep.reinitialised {
        tracing::warn!(
            "{k}: the checkpoint's {s:?} does not fit the model's input width ({} channels); re-initialised",
            cfg.embed.in_channels
        );
    }
    tracing::info!("loaded {} in {:.1} s", from.display(), t0.elapsed().as_secs_f64());
    models::import::save_burnpack(&m, to)?;
    tracing::info!("wrote {}", to.display());
    Ok(())
}
