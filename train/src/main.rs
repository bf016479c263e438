#![recursion_limit = "256"]
//! `train`: Metric-VGGT fine-tuning (`recon`), video-model training (`videogen`) and benchmarks.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use data::config::{Loaded, load};
use std::path::{Path, PathBuf};

mod bench_dit;
mod bench_dit_memory;
mod bench_peak;
mod bench_recon_memory;
mod cli_dist;
use cli_dist::{DistArgs, steps_bar};
mod cli_bench;
mod cli_bench_vggt;
mod cli_videogen;
mod convert;
use convert::{convert, convert_dit};

#[derive(Parser)]
#[command(
    name = "train",
    about = "r2e2r training: Metric-VGGT (recon), the multi-view video DiT (videogen), benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Experiment config (TOML; `extends` chains allowed).
    #[arg(long)]
    config: PathBuf,
    /// Override a key: `--set optim.lr_heads=2e-4` (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
    /// Continue the run in this folder.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Resolve and validate the config, prepare the run folder, and stop.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    dist: DistArgs,
}

#[derive(Subcommand)]
enum Cmd {
    /// Metric-VGGT hybrid real+sim fine-tuning.
    Recon(RunArgs),
    /// The point-cloud comparison picture of trained recon runs on one held-out sample of the
    /// config's first `data.eval_real` root (true cloud first, then one panel per run).
    ReconFigure {
        #[arg(long)]
        config: PathBuf,
        #[arg(long = "set")]
        sets: Vec<String>,
        /// Run folders holding `model.bpk`.
        #[arg(long, num_args = 1..)]
        runs: Vec<PathBuf>,
        /// Sample index within the held-out set.
        #[arg(long, default_value_t = 0)]
        sample: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// Multi-view Cosmos DiT training.
    Videogen(RunArgs),
    /// The small visuomotor policy on LeRobot datasets (`configs/policy/*.toml`).
    Policy(RunArgs),
    /// Convert network weights: any supported checkpoint (`.safetensors`, `.pt`, `.pth`, `.bpk`)
    /// into burn's native `.bpk` (fast to load) or into `.safetensors` with upstream key names
    /// (for PyTorch users).
    Convert {
        /// Network: `vggt` or `dit` (the multi-view video transformer).
        #[arg(long, default_value = "vggt")]
        model: String,
        /// Size preset: `vggt_1b`, `mid`, `tiny` (vggt); `r2e2r_2b`, `ge_sim_2b`, `tiny` or
        /// `json:<config.json>` (dit).
        #[arg(long, default_value = "vggt_1b")]
        preset: String,
        #[arg(long)]
        from: PathBuf,
        #[arg(long)]
        to: PathBuf,
        /// dit: re-initialise a patch embedding of another input width (GE-Sim's 26 channels
        /// into the 32-channel model) instead of failing; logged.
        #[arg(long)]
        reinit_patch_embed: bool,
    },
    /// Print benchmark tables (backend matmul / ViT block, AV1 decode, synthetic rendering).
    Bench {
        /// Comma-separated: backend, decode, synth, gemm (measured FP32 peak and matmuls on block shapes), gemm-bf16 (the bf16 linear beside PyTorch's bf16 matmul), vggt[:tiny|fixture|mid] (all cases, or those named so), vggt-parts, recon-step[:tiny|mid], vggt-1b-f32, vggt-1b-bf16,
        /// dit (video DiT forward / training step), dit-2b-memory[-f32][:BLOCKS] (r2e2r_2b forward memory and time),
        /// recon-memory:PRESET[:D1+D2] (a recon step's peak memory with and without gradient checkpointing,
        /// optionally with D DINO blocks and D frame/global pairs), dit-train-memory[:L1+L2[:HxW]] (the same for
        /// a r2e2r_2b training step with L of its 28 blocks at H×W latents)
        /// (run the two vggt-1b rows as separate invocations: the default dtype is per process).
        #[arg(long, default_value = "backend,decode,synth")]
        what: String,
        /// Token counts for the ViT block (768 = 3×256, 4122 = 3×(1369+5), VGGT at 518²).
        #[arg(long, default_value = "768,4122")]
        tokens: String,
        /// Frames of the 640×480 synthetic episode used by the decode/synth benchmarks.
        #[arg(long, default_value_t = 90)]
        frames: usize,
        /// Python with torch: adds PyTorch columns and burn/PyTorch ratios to the vggt table
        /// (runs `scripts/torch_vggt.py` with the same config, input and thread count).
        #[arg(long)]
        torch: Option<String>,
        /// A checkout of facebookresearch/vggt (never part of this repository): the vggt table
        /// also times upstream's own model code on the mid config (`scripts/upstream_vggt.py`,
        /// with `--torch`'s Python) and counts each ratio against the faster of the two; the
        /// vggt-1b-f32 / vggt-1b-bf16 rows time upstream's VGGT-1B in the same dtype beside ours.
        #[arg(long)]
        upstream_vggt: Option<String>,
    },
}

fn prepare_run<T: serde::de::DeserializeOwned>(
    a: &RunArgs,
    name_of: impl Fn(&T) -> (String, String),
) -> Result<(T, Loaded, PathBuf)> {
    let loaded = load(&a.config, &a.sets)?;
    let cfg: T = loaded.parse()?;
    let (out_dir, name) = name_of(&cfg);
    let dir = a.resume.clone().unwrap_or_else(|| Path::new(&out_dir).join(&name));
    // A resume with another config is refused before anything in the run folder changes.
    if a.resume.is_some() {
        check_resume(&dir, &loaded.resolved())?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating run folder {}", dir.display()))?;
    let p = loaded.write_resolved(&dir)?;
    tracing::info!("resolved config written to {}", p.display());
    Ok((cfg, loaded, dir))
}

fn main() -> Result<()> {
    // SAFETY: first statement of main, before any thread is started.
    unsafe { data::video::quiet_encoder_logs() };
    let tuned_malloc = models::backend::tune_allocator();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    if let Some(hint) = models::backend::spin_hint() {
        tracing::warn!("{hint}");
    }
    tracing::debug!("malloc trim/mmap thresholds tuned: {tuned_malloc}");
    let cli = Cli::parse();
    // The whole command on a worker of the kernels' pool (`on_pool_worker`).
    models::backend::on_pool_worker(move || run_cmd(cli))
}

fn run_cmd(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Recon(a) => {
            let (cfg, loaded, dir) =
                prepare_run::<train::recon::config::ReconConfig>(&a, |c| (c.run.out_dir.clone(), c.run.name.clone()))?;
            if !a.dry_run {
                a.dist.init()?;
                run_recon(&cfg, &loaded, &dir, a.resume.is_some())?;
            }
        }
        Cmd::Policy(a) => {
            let (cfg, loaded, dir) =
                prepare_run::<train::policy::PolicyTrainConfig>(&a, |c| (c.run.out_dir.clone(), c.run.name.clone()))?;
            anyhow::ensure!(
                a.dist.world_size <= 1,
                "train policy runs in one process (WORLD_SIZE is {})",
                a.dist.world_size
            );
            if !a.dry_run {
                use models::backend::{NAME, Train, device};
                tracing::info!("backend `{NAME}`, run folder {}", dir.display());
                let bar = indicatif::ProgressBar::new(cfg.run.steps as u64);
                bar.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]",
                    )
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
                );
                let loss = train::policy::train::<Train>(
                    &cfg,
                    &loaded.resolved(),
                    &dir,
                    &device::<Train>(),
                    None,
                    &mut |s, l| {
                        bar.set_position(s);
                        bar.set_message(format!("L1 {l:.4}"));
                    },
                )?;
                bar.finish_and_clear();
                tracing::info!("final L1 loss {loss:.4}; wrote {}", dir.join("model.bpk").display());
            }
        }
        Cmd::Videogen(a) => {
            let (cfg, loaded, dir) = prepare_run::<train::videogen::config::VideogenConfig>(&a, |c| {
                (c.run.out_dir.clone(), c.run.name.clone())
            })?;
            if !a.dry_run {
                a.dist.init()?;
                cli_videogen::run_videogen(&cfg, &loaded, &dir, a.resume.is_some())?;
            }
        }
        Cmd::ReconFigure { config, sets, runs, sample, out } => recon_figure(&config, &sets, &runs, sample, &out)?,
        Cmd::Bench { what, tokens, frames, torch, upstream_vggt } => {
            cli_bench::run_bench(&what, &tokens, frames, torch.as_deref(), upstream_vggt.as_deref())?
        }
        Cmd::Convert { model, preset, from, to, reinit_patch_embed } => {
            if model == "dit" {
                convert_dit(&preset, &from, &to, reinit_patch_embed)?
            } else {
                convert(&model, &preset, &from, &to)?
            }
        }
    }
    Ok(())
}

/// The TOML body of a resolved config (its `#` header names files and the git revision).
fn config_body(s: &str) -> String {
    s.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n")
}

/// `--resume DIR`: the latest checkpoint must come from the same resolved config.
pub(crate) fn check_resume(dir: &Path, resolved: &str) -> Result<()> {
    match train::checkpoint::latest(dir) {
        Some(ck) => {
            let st: train::checkpoint::RunState = data::atomic::read_json(&ck.join("state.json"))?;
            anyhow::ensure!(
                config_body(&st.config) == config_body(resolved),
                "--resume {}: the config differs from the one this run was started with ({}); resume with the \
                 same --config and --set values",
                dir.display(),
                ck.join("state.json").display()
            );
            tracing::info!("resuming from {} (step {})", ck.display(), st.step);
        }
        None => tracing::info!("--resume {}: no checkpoint yet, starting from step 0", dir.display()),
    }
    Ok(())
}

fn run_recon(cfg: &train::recon::config::ReconConfig, loaded: &Loaded, dir: &Path, resume: bool) -> Result<()> {
    use models::backend::{NAME, Train};
    use train::recon::trainer::{Event, train};
    let resolved = loaded.resolved();
    tracing::info!("backend `{NAME}`, run folder {}", dir.display());
    let bar = steps_bar(cfg.run.steps as u64);
    let mut on = |e: &Event| match e {
        Event::Start { first_step, train_samples, .. } => {
            bar.set_position(*first_step);
            tracing::info!("{train_samples} training samples");
        }
        Event::Step { step, terms, samples_per_s, lr_heads, .. } => {
            bar.set_position(*step);
            let obj = terms.first().map_or(f64::NAN, |t| t.1);
            bar.set_message(format!("loss {obj:.4}  lr {lr_heads:.2e}  {samples_per_s:.2} samples/s"));
        }
        Event::Eval { step, set, metrics } => bar.println(format!(
            "step {step} eval {set}: AbsRel {:.4}  δ<1.25 {:.3}  RMSE {:.4} m  rot {:.2}°  trans {:.4} m  AUC@30 {:.3}",
            metrics.abs_rel,
            metrics.delta_1_25,
            metrics.rmse_m,
            metrics.rot_err_deg,
            metrics.trans_err_m,
            metrics.auc30
        )),
        Event::Checkpoint { dir, .. } => bar.println(format!("checkpoint {}", dir.display())),
    };
    let devs = models::backend::devices(cfg.run.devices);
    if devs.len() > 1 {
        tracing::info!("data parallel over {} devices: {devs:?}", devs.len());
    }
    let model = train::<Train>(cfg, &resolved, dir, resume, None, &devs, &mut on)?;
    bar.finish();
    if !::train::dist::world().is_main() {
        return Ok(());
    }
    let st = dir.join("model.safetensors");
    models::vggt::import::export_safetensors(&model, &st)?;
    models::import::save_burnpack(&model, &dir.join("model.bpk"))?;
    let png = dir.join("metrics.png");
    train::plot::plot_metrics(&dir.join("metrics.jsonl"), &png)?;
    tracing::info!("wrote {} (upstream key names), model.bpk and {}", st.display(), png.display());
    Ok(())
}

fn recon_figure(config: &Path, sets: &[String], runs: &[PathBuf], sample: usize, out: &Path) -> Result<()> {
    use models::backend::{Inner, device};
    use train::recon::{data, figure, trainer};
    let cfg: train::recon::config::ReconConfig = load(config, sets)?.parse()?;
    let root = cfg.data.eval_real.first().context("the config has no data.eval_real root")?;
    let src = data::Source::open(Path::new(root), ::data::frames::Variant::Real)?;
    anyhow::ensure!(sample < src.samples.len(), "--sample {sample}: {root} has {} samples", src.samples.len());
    let base = cfg.data.aug.base_width;
    let hw = (((base as f64 * cfg.data.eval_aspect / 14.0).floor() as usize * 14).max(14), base);
    let mut rng = train::run::rng_for(0, 0);
    let b = trainer::prepare(
        data::load_sample(&src, sample, cfg.data.images_per_sample, hw, &cfg.data.aug, false, &mut rng)?,
        &cfg,
    );
    let s = b.s;
    let truth: Vec<[f32; 12]> =
        (0..s).map(|v| b.extrinsics[v * 12..][..12].try_into().expect("12 extrinsic values per view")).collect();
    let mut panels = vec![("TRUTH".to_string(), figure::points(&b, &b.depths, &truth))];
    let dev = device::<Inner>();
    for r in runs {
        let mut m = models::vggt::VggtConfig::preset(&cfg.model.preset).context("model.preset")?.init::<Inner>(&dev);
        m.load_checkpoint(&r.join("model.bpk"))
            .with_context(|| format!("loading {}", r.join("model.bpk").display()))?;
        let o = m.forward(trainer::images::<Inner>(&b, &dev));
        let depth: Vec<f32> = o
            .depth
            .context("depth head")?
            .into_data()
            .convert::<f32>()
            .into_vec()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let pose: Vec<f32> = o
            .pose_enc_list
            .last()
            .context("camera head")?
            .clone()
            .into_data()
            .convert::<f32>()
            .into_vec()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let name = r.file_name().map(|n| n.to_string_lossy().to_uppercase().replace('_', " ")).unwrap_or_default();
        panels.push((name, figure::points(&b, &depth, &figure::extrinsics_from_pose(&pose, s))));
    }
    let img = figure::render(&panels, 320, &|img, x, y, t| ::data::plot::text(img, x, y, t, image::Rgb([0, 0, 0])));
    ::data::atomic::write_with(out, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| ::data::error::DataError::Image { path: tmp.into(), msg: e.to_string() })
    })?;
    tracing::info!("wrote {}", out.display());
    Ok(())
}
