//! `infer`: the data-generation binary: `infer synth` (the synthetic tabletop world) and
//! `infer frames` (export to Metric-VGGT frame folders).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use data::synth::{Flavor, ParamLayout, SynthConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "infer", about = "r2e2r data generation: synthetic episodes, reconstruction, editing, video generation")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write synthetic episodes in the AgiBot-World (real) or AgiBot-DigitalWorld (sim) layout,
    /// with ground truth, deterministic per seed. Complete episodes already in DIR are kept.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        #[arg(long, default_value = "real")]
        flavor: Flavor,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 300)]
        frames: usize,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        #[arg(long, default_value_t = 9001)]
        task_id: u64,
        /// Add a third object (a cup).
        #[arg(long)]
        with_cup: bool,
        /// Camera-parameter layout of the real flavour: `parameters/<t>/<e>/camera` (alpha) or
        /// `parameters/<t>/<e>/parameters/camera` (beta).
        #[arg(long, default_value = "beta")]
        param_layout: String,
    },
    /// Export synthetic episodes into Metric-VGGT frame folders (real or sim variant).
    Frames {
        /// A root written by `infer synth`.
        #[arg(long)]
        from: PathBuf,
        #[arg(long, default_value = "real")]
        flavor: Flavor,
        #[arg(long)]
        out: PathBuf,
        /// Keep every k-th frame.
        #[arg(long, default_value_t = 10)]
        every: usize,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into())).with_writer(std::io::stderr).init();
    match Cli::parse().cmd {
        Cmd::Synth { out, episodes, flavor, seed, frames, width, height, task_id, with_cup, param_layout } => {
            let param_layout = match param_layout.as_str() {
                "alpha" => ParamLayout::Alpha,
                "beta" => ParamLayout::Beta,
                o => anyhow::bail!("--param-layout must be alpha or beta, not `{o}`"),
            };
            anyhow::ensure!(frames >= 60, "--frames must be at least 60 (the scripted demo needs its phases)");
            anyhow::ensure!(width >= 64 && height >= 64 && width % 2 == 0 && height % 2 == 0, "--width/--height must be even and at least 64 (AV1 encoder limits)");
            let cfg = SynthConfig { flavor, episodes, frames, seed, width, height, task_id, with_cup, param_layout };
            let bar = ProgressBar::new((episodes * frames) as u64);
            bar.set_style(ProgressStyle::with_template("{spinner} synth [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})").expect("valid template").progress_chars("=> "));
            let t0 = std::time::Instant::now();
            let ids = data::synth::generate(&out, &cfg, &|d, _| bar.set_position(d as u64)).with_context(|| format!("writing synthetic episodes into {}", out.display()))?;
            bar.finish_and_clear();
            let secs = t0.elapsed().as_secs_f64();
            tracing::info!("wrote {} {:?} episode(s) to {} in {:.1} s ({:.1} frames/s, 3 views each): {}", ids.len(), flavor, out.display(), secs, (episodes * frames) as f64 / secs, ids.join(", "));
        }
        Cmd::Frames { from, flavor, out, every } => {
            let n = data::synth::export::export_frames(&from, flavor, &out, every).with_context(|| format!("exporting {} into frame folders", from.display()))?;
            tracing::info!("wrote {n} frame-folder samples to {}", out.display());
        }
    }
    Ok(())
}
