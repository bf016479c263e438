//! `infer videogen`: a trained video model over edited demos (or AgiBot-World episodes, measured
//! against their true frames), chunk by chunk with progress bars.

use anyhow::{Context, Result};
use burn::backend::Flex;
use data::vgep::Enabled;
use edit::videogen::{contact_sheet, measure, open_demo, write_generated};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use train::videogen::generate::{GenOptions, Generator};

#[derive(clap::Args)]
pub struct VideogenArgs {
    /// A `train videogen` run folder (or one of its checkpoint folders).
    #[arg(long)]
    pub run: PathBuf,
    /// Edited demo folders written by `infer edit` (repeatable, or several after one flag).
    #[arg(long, num_args = 1.., conflicts_with = "root")]
    pub demo: Vec<PathBuf>,
    /// Or: an AgiBot-World root, with --task and --episode; the generated frames are measured
    /// against the episode's own video (PSNR / SSIM in metrics.json).
    #[arg(long, requires = "task")]
    pub root: Option<PathBuf>,
    #[arg(long)]
    pub task: Option<String>,
    #[arg(long, num_args = 1..)]
    pub episode: Vec<String>,
    /// Depth of an episode: `truth`, `noisy` (synthetic ground truth) or an annotation root.
    #[arg(long, default_value = "truth")]
    pub depth: String,
    #[arg(long)]
    pub out: PathBuf,
    /// Euler steps per chunk.
    #[arg(long, default_value_t = 6)]
    pub steps: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pair memory frames with the conditions four frames earlier, as the released script does.
    #[arg(long)]
    pub off_by_four: bool,
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Zero a condition (the released ablation switches).
    #[arg(long)]
    pub no_depth: bool,
    #[arg(long)]
    pub no_canny: bool,
    #[arg(long)]
    pub no_action: bool,
    #[arg(long)]
    pub no_raymap: bool,
}

pub fn run(a: VideogenArgs) -> Result<()> {
    let dev = Default::default();
    let t = train::videogen::trainer::load_run::<Flex>(&a.run, &dev).with_context(|| format!("loading the video model from {}", a.run.display()))?;
    let c = &t.cfg.conditions;
    let on = Enabled { traj: c.traj && !a.no_action, rays: c.rays && !a.no_raymap, depth: c.depth && !a.no_depth, canny: c.canny && !a.no_canny };
    let size = (t.cfg.data.sample_size[0], t.cfg.data.sample_size[1]);
    let o = GenOptions { size, chunk: t.cfg.data.chunk, n_prev: t.cfg.data.n_previous, steps: a.steps, on, off_by_four: a.off_by_four, max_frames: a.max_frames, seed: a.seed };
    let g = Generator { cfg: &t.model, dit: &t.dit, codec: &t.codec, prompt: t.prompt.clone(), prediction: t.cfg.model.prediction };
    let mut jobs: Vec<(String, data::vgep::Episode, bool)> = vec![];
    for d in &a.demo {
        jobs.push((d.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(), open_demo(d).with_context(|| format!("reading demo {}", d.display()))?, false));
    }
    if let Some(root) = &a.root {
        let task = a.task.as_deref().unwrap_or_default();
        anyhow::ensure!(!a.episode.is_empty(), "--root needs --episode");
        for e in &a.episode {
            let kind = train::videogen::data::depth_kind(&a.depth, a.seed);
            jobs.push((format!("{task}_{e}"), data::vgep::Episode::open(root, task, e, &kind, false)?, true));
        }
    }
    anyhow::ensure!(!jobs.is_empty(), "nothing to generate: give --demo DIR… or --root/--task/--episode");
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut summary = vec![];
    for (name, ep, truth) in &jobs {
        if a.out.join(name).exists() {
            tracing::info!("{name}: already generated, kept");
            continue;
        }
        let bar = ProgressBar::new(0);
        bar.set_style(ProgressStyle::with_template("{prefix} {bar:30} {pos}/{len} chunks [{elapsed_precise} < {eta_precise}]").unwrap_or_else(|_| ProgressStyle::default_bar()));
        bar.set_prefix(name.clone());
        let frames = g.episode(ep, &o, &mut |k, n| {
            bar.set_length(n as u64);
            bar.set_position(k as u64);
        })?;
        bar.finish_and_clear();
        let metrics = if *truth {
            let (p, s, pv) = measure(ep, &frames, size)?;
            tracing::info!("{name}: {} frames, PSNR {p:.2} dB (head {:.2}, left {:.2}, right {:.2}), SSIM {s:.4}", frames.len(), pv[0], pv[1], pv[2]);
            let m = serde_json::json!({ "frames": frames.len(), "psnr": p, "ssim": s, "psnr_per_view": pv, "depth": a.depth, "steps": a.steps, "seed": a.seed, "off_by_four": a.off_by_four, "conditions": { "depth": on.depth, "canny": on.canny, "traj": on.traj, "rays": on.rays } });
            summary.push(m.clone());
            Some((m, contact_sheet(ep, &frames, size, 10)?))
        } else {
            None
        };
        let d = write_generated(&a.out, name, &frames, size, metrics)?;
        tracing::info!("wrote {} ({} frames per view)", d.display(), frames.len());
    }
    if !summary.is_empty() {
        let n = summary.len() as f64;
        let mean = |k: &str| summary.iter().filter_map(|m| m[k].as_f64()).sum::<f64>() / n;
        tracing::info!("mean over {} episode(s): PSNR {:.2} dB, SSIM {:.4}", summary.len(), mean("psnr"), mean("ssim"));
    }
    Ok(())
}
