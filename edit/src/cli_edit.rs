//! `infer edit`: the command-line face of `edit::pipeline` (progress bars, the timing table).

use anyhow::{Context, Result};
use edit::config::EditConfig;
use edit::pipeline::{Event, Job, Summary};
use edit::source::{DepthSource, SourceDemo};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[derive(clap::Args)]
pub struct EditArgs {
    /// Edit config (TOML; `extends` allowed), e.g. configs/edit/synth_world.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Override config keys: `--set generation.seed=3` (TOML values).
    #[arg(long = "set")]
    pub sets: Vec<String>,
    /// AgiBot-World root holding the source episode (as `infer synth` writes it).
    #[arg(long)]
    pub root: PathBuf,
    #[arg(long)]
    pub task: String,
    /// Episode id; the task's first episode when omitted.
    #[arg(long)]
    pub episode: Option<String>,
    /// Depth of the source: `truth`, `noisy` (synthetic ground truth, clean or corrupted),
    /// `recon` (Metric-VGGT on every frame, needs --weights) or a folder
    /// `<dir>/<view>/<i:06>.png` of 16-bit mm depth.
    #[arg(long, default_value = "truth")]
    pub depth: String,
    /// Metric-VGGT checkpoint for `--depth recon` (.safetensors, .pt, .pth or .bpk).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Network size for `--depth recon`: vggt_1b, mid or tiny.
    #[arg(long, default_value = "vggt_1b")]
    pub preset: String,
    #[arg(long)]
    pub out: PathBuf,
    /// Demos to generate (default: the config's `generation.n_gen_per_source`).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Use only the first N source frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Score every k-th output frame against the synthetic ground truth (0: off).
    #[arg(long, default_value_t = 0)]
    pub eval_every: usize,
}

fn first_episode(root: &Path, task: &str) -> Result<String> {
    Ok(data::agibot::episode_ids(root, task)?.remove(0))
}

pub fn run(a: EditArgs) -> Result<()> {
    let loaded = data::config::load(&a.config, &a.sets)?;
    let cfg: EditConfig = loaded.parse()?;
    cfg.validate().map_err(|e| anyhow::anyhow!("{}: {e}", a.config.display()))?;
    let episode = match &a.episode {
        Some(e) => e.clone(),
        None => first_episode(&a.root, &a.task)?,
    };
    let t0 = std::time::Instant::now();
    let src = if a.depth == "recon" {
        use models::backend::{Inner, device};
        let weights = a.weights.as_ref().context("--depth recon needs --weights")?;
        let vcfg = models::vggt::VggtConfig::preset(&a.preset)
            .with_context(|| format!("--preset must be vggt_1b, mid or tiny, not `{}`", a.preset))?;
        let dev = device::<Inner>();
        let mut model = vcfg.init::<Inner>(&dev);
        model.load_checkpoint(weights).with_context(|| format!("loading {}", weights.display()))?;
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("{spinner} recon [{bar:30}] {pos}/{len} frames ({per_sec}, eta {eta})")
                .expect("the progress template is valid")
                .progress_chars("=> "),
        );
        let s = SourceDemo::reconstruct(
            &a.root,
            &a.task,
            &episode,
            &model,
            &dev,
            cfg.confidence_thres,
            a.max_frames,
            &|d, n| {
                bar.set_length(n as u64);
                bar.set_position(d as u64);
            },
        );
        bar.finish_and_clear();
        s.with_context(|| format!("reconstructing source episode {}/{episode}", a.task))?
    } else {
        let depth: DepthSource = a.depth.parse().map_err(|e: String| anyhow::anyhow!(e))?;
        SourceDemo::open(&a.root, &a.task, &episode, &depth, a.max_frames)
            .with_context(|| format!("loading source episode {}/{episode}", a.task))?
    };
    let load_s = t0.elapsed().as_secs_f64();
    tracing::info!("source {}: {} frames, 3 × {}×{}, loaded in {load_s:.1} s", src.name, src.n, src.width, src.height);
    let base = a.config.parent().unwrap_or(Path::new("."));
    let robot = edit::robot::RobotModel::load(&cfg.robot, base)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // Resuming into a folder written with another config would mix demos of two recipes.
    let prev = a.out.join("config.resolved.toml");
    if prev.exists() {
        let old = std::fs::read_to_string(&prev).with_context(|| format!("reading {}", prev.display()))?;
        let body = |s: &str| s.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n");
        anyhow::ensure!(
            body(&old) == body(&loaded.resolved()),
            "{} was written with another config; use another --out or the same config to resume",
            prev.display()
        );
    }
    loaded.write_resolved(&a.out)?;
    let n_demos = a.demos.unwrap_or(cfg.generation.n_gen_per_source);
    let multi = MultiProgress::new();
    let demos = multi.add(ProgressBar::new(n_demos as u64));
    demos.set_style(
        ProgressStyle::with_template("{spinner} edit  [{bar:30}] {pos}/{len} demos {msg}")
            .expect("the progress template is valid")
            .progress_chars("=> "),
    );
    let frames = multi.add(ProgressBar::new(0));
    frames.set_style(
        ProgressStyle::with_template("      frames [{bar:30}] {pos}/{len} ({per_sec}, eta {eta})")
            .expect("the progress template is valid")
            .progress_chars("=> "),
    );
    let done = Mutex::new(0usize);
    let on = |e: Event| match e {
        Event::Stage(s) => demos.set_message(s.to_string()),
        Event::Demo { index, frames: n, .. } => {
            demos.set_position(index as u64);
            demos.set_message(format!("demo {index}"));
            frames.reset();
            frames.set_length(n as u64);
        }
        Event::Frames { done: d, .. } => {
            frames.set_position(d as u64);
            *done.lock().expect("no worker panicked holding the lock") += 0;
        }
    };
    let t1 = std::time::Instant::now();
    let job = Job {
        cfg: &cfg,
        src: &src,
        robot: &robot,
        out: &a.out,
        n_demos,
        eval_every: a.eval_every,
        keep: None,
        truth_views: false,
    };
    let s = edit::pipeline::run(&job, &on)?;
    let secs = t1.elapsed().as_secs_f64();
    demos.finish_and_clear();
    frames.finish_and_clear();
    report(&s, load_s, secs, &a.out)?;
    Ok(())
}

fn report(s: &Summary, load_s: f64, secs: f64, out: &Path) -> Result<()> {
    let new: Vec<_> = s.demos.iter().filter(|d| !d.resumed).collect();
    let frames: usize = new.iter().map(|d| d.frames).sum();
    let r = &s.rejections;
    println!(
        "demos: {} ({} new, {} kept from an earlier run) in {}",
        s.demos.len(),
        new.len(),
        s.demos.len() - new.len(),
        out.display()
    );
    println!(
        "candidates checked {}: rejected {} out of IK reach, {} overlapping, {} wrong side; {} plans failed",
        r.checked,
        r.ik,
        r.overlap,
        r.order,
        s.failed_plans.len()
    );
    for f in s.failed_plans.iter().take(5) {
        println!("  {f}");
    }
    let t = &s.timings;
    println!("\n| stage | seconds | share |\n|---|---|---|");
    let total = load_s + secs;
    for (n, v) in [
        ("load source", load_s),
        ("segment", t.segment_s),
        ("background", t.background_s),
        ("sample layouts", t.sample_s),
        ("plan", t.plan_s),
        ("compose frames", t.compose_s),
        ("canny", t.canny_s),
        ("write (beside composition)", t.write_s),
        ("ground-truth scoring", t.eval_s),
    ] {
        println!("| {n} | {v:.2} | {:.0} % |", 100.0 * v / total);
    }
    println!("| total | {total:.2} | |");
    if frames > 0 {
        println!(
            "\n{frames} output frames × 3 views: {:.1} frames/s end to end, {:.1} frames/s for the frames (compose, \
             canny and write)",
            frames as f64 / secs,
            frames as f64 / t.frames_s
        );
    }
    if let Some(d) = new.first() {
        let mb = |p: &Path| data::atomic::tree_bytes(p) as f64 / 1e6;
        let file = |f: &str| std::fs::metadata(d.path.join(f)).map(|m| m.len() as f64 / 1e6).unwrap_or(0.0);
        println!(
            "size per demo: {:.1} MB (depthmap.npz {:.1} MB, depthmap_canny.npz {:.1} MB)",
            mb(&d.path),
            file("depthmap.npz"),
            file("depthmap_canny.npz")
        );
    }
    for d in &s.demos {
        if let Some(e) = &d.eval {
            println!("{}: {}", d.name, e);
        }
    }
    let summary = serde_json::json!({
        "demos": s.demos,
        "rejections": s.rejections,
        "failed_plans": s.failed_plans,
        "timings": s.timings,
        "load_s": load_s,
        "parsed": s.parsed,
        "segmentation": s.segmentation,
    });
    data::atomic::write_json(&out.join("edit_summary.json"), &summary)?;
    Ok(())
}
