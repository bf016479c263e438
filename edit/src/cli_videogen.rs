//! `infer videogen`: a trained video model over edited demos (or AgiBot-World episodes, measured
//! against their true frames), chunk by chunk with progress bars.

use anyhow::{Context, Result};
use data::vgep::Enabled;
use edit::videogen::{contact_sheet, measure, open_demo, write_generated};
use indicatif::{ProgressBar, ProgressStyle};
use models::backend::{Inner, device};
use models::videogen::generate::{GenOptions, Generator};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct VideogenArgs {
    /// A `train videogen` run folder (or one of its checkpoint folders).
    #[arg(long, required_unless_present = "baseline")]
    pub run: Option<PathBuf>,
    /// Instead of a model, a reference measured the same way: `first-frame` repeats the first
    /// frame (what a model that only copies its memory would output).
    #[arg(long, value_enum, conflicts_with = "run", requires = "root")]
    pub baseline: Option<Baseline>,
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
    /// Depth normalisation of the conditions: over the whole `episode` (released inference) or
    /// over each chunk's `window` (memory + future frames), as training normalises each sample.
    #[arg(long, value_enum, default_value = "episode")]
    pub depth_range: DepthRange,
    /// Working size (rows, columns) of `--baseline` (a model uses its training size).
    #[arg(long, num_args = 2, default_values_t = [48, 64])]
    pub size: Vec<usize>,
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

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthRange {
    Episode,
    Window,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Baseline {
    FirstFrame,
}

pub fn run(a: VideogenArgs) -> Result<()> {
    if let Some(b) = a.baseline {
        return baseline(&a, b);
    }
    let dev = device::<Inner>();
    let run = a.run.as_ref().context("--run (a `train videogen` run folder) is required")?;
    let t = models::videogen::load::load_run::<Inner>(run, &dev)
        .with_context(|| format!("loading the video model from {}", run.display()))?;
    let c = &t.spec.conditions;
    let on = Enabled {
        traj: c.traj && !a.no_action,
        rays: c.rays && !a.no_raymap,
        depth: c.depth && !a.no_depth,
        canny: c.canny && !a.no_canny,
    };
    let size = (t.spec.data.sample_size[0], t.spec.data.sample_size[1]);
    let o = GenOptions {
        size,
        chunk: t.spec.data.chunk,
        n_prev: t.spec.data.n_previous,
        steps: a.steps,
        on,
        off_by_four: a.off_by_four,
        max_frames: a.max_frames,
        window_depth_range: a.depth_range == DepthRange::Window,
        seed: a.seed,
    };
    let g = Generator { cfg: &t.model, dit: &t.dit, codec: &t.codec, prompt: t.prompt.clone(), model: &t.spec.model };
    let t0 = std::time::Instant::now();
    let mut made = 0usize;
    generate_all(
        &a,
        size,
        &mut |ep, name| {
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix} {bar:30} {pos}/{len} chunks [{elapsed_precise} < {eta_precise}]",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_prefix(name.to_string());
            let frames = g.episode(ep, &o, &mut |k, n| {
                bar.set_length(n as u64);
                bar.set_position(k as u64);
            })?;
            bar.finish_and_clear();
            made += frames.len().saturating_sub(1);
            Ok(frames)
        },
        on,
    )?;
    let secs = t0.elapsed().as_secs_f64();
    if made > 0 {
        tracing::info!(
            "generated {made} frames per view in {secs:.1} s ({:.2} frames/s, 3 views each, measuring and \
             writing included)",
            made as f64 / secs
        );
    }
    Ok(())
}

/// The first frame repeated over each episode, measured and written as a model's output.
fn baseline(a: &VideogenArgs, b: Baseline) -> Result<()> {
    let Baseline::FirstFrame = b;
    let size = (a.size[0], a.size[1]);
    let on = Enabled { traj: false, rays: false, depth: false, canny: false };
    generate_all(a, size, &mut |ep, _| Ok(edit::videogen::first_frame_repeated(ep, size)?), on)
}

type Make<'a> = dyn FnMut(&data::vgep::Episode, &str) -> Result<Vec<[Vec<f32>; 3]>> + 'a;

/// Open the jobs of `a`, make each one's frames, measure episodes against their truth, write.
fn generate_all(a: &VideogenArgs, size: (usize, usize), make: &mut Make<'_>, on: Enabled) -> Result<()> {
    let mut jobs: Vec<(String, data::vgep::Episode, bool)> = vec![];
    for d in &a.demo {
        jobs.push((
            d.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            open_demo(d).with_context(|| format!("reading demo {}", d.display()))?,
            false,
        ));
    }
    if let Some(root) = &a.root {
        let task = a.task.as_deref().unwrap_or_default();
        anyhow::ensure!(!a.episode.is_empty(), "--root needs --episode");
        for e in &a.episode {
            let kind = data::vgep::DepthKind::parse(&a.depth, a.seed);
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
        let mut frames = make(ep, name)?;
        if let Some(m) = a.max_frames {
            frames.truncate(m.max(1));
        }
        let metrics = if *truth {
            let (p, s, pv) = measure(ep, &frames, size)?;
            tracing::info!(
                "{name}: {} frames, PSNR {p:.2} dB (head {:.2}, left {:.2}, right {:.2}), SSIM {s:.4}",
                frames.len(),
                pv[0],
                pv[1],
                pv[2]
            );
            let m = serde_json::json!({
                "frames": frames.len(),
                "psnr": p,
                "ssim": s,
                "psnr_per_view": pv,
                "depth": a.depth,
                "steps": a.steps,
                "seed": a.seed,
                "off_by_four": a.off_by_four,
                "depth_range": format!("{:?}", a.depth_range).to_lowercase(),
                "baseline": a.baseline.map(|b| format!("{b:?}")),
                "conditions": { "depth": on.depth, "canny": on.canny, "traj": on.traj, "rays": on.rays },
            });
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
