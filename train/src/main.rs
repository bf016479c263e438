#![recursion_limit = "256"]
//! `train`: Metric-VGGT fine-tuning (`recon`), video-model training (`videogen`) and benchmarks.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use train::bench;
use train::config::{Loaded, load};

mod bench_dit;
mod cli_videogen;
mod convert;
use convert::{convert, convert_dit};

#[derive(Parser)]
#[command(name = "train", about = "r2e2r training: Metric-VGGT (recon), the multi-view video DiT (videogen), benchmarks")]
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
        /// Comma-separated: backend, decode, synth, vggt, vggt-parts, recon-step, vggt-1b-f32, vggt-1b-bf16,
        /// dit (video DiT forward / training step), dit-2b-memory[:BLOCKS] (r2e2r_2b forward memory)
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
    },
}

fn prepare_run<T: serde::de::DeserializeOwned>(a: &RunArgs, name_of: impl Fn(&T) -> (String, String)) -> Result<(T, Loaded, PathBuf)> {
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
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into())).with_writer(std::io::stderr).init();
    match Cli::parse().cmd {
        Cmd::Recon(a) => {
            let (cfg, loaded, dir) = prepare_run::<train::recon::config::ReconConfig>(&a, |c| (c.run.out_dir.clone(), c.run.name.clone()))?;
            if !a.dry_run {
                run_recon(&cfg, &loaded, &dir, a.resume.is_some())?;
            }
        }
        Cmd::Videogen(a) => {
            let (cfg, loaded, dir) = prepare_run::<train::videogen::config::VideogenConfig>(&a, |c| (c.run.out_dir.clone(), c.run.name.clone()))?;
            if !a.dry_run {
                cli_videogen::run_videogen(&cfg, &loaded, &dir, a.resume.is_some())?;
            }
        }
        Cmd::ReconFigure { config, sets, runs, sample, out } => recon_figure(&config, &sets, &runs, sample, &out)?,
        Cmd::Bench { what, tokens, frames, torch } => run_bench(&what, &tokens, frames, torch.as_deref())?,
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
    match train::recon::checkpoint::latest(dir) {
        Some(ck) => {
            let st: train::recon::checkpoint::RunState = data::atomic::read_json(&ck.join("state.json"))?;
            anyhow::ensure!(config_body(&st.config) == config_body(resolved), "--resume {}: the config differs from the one this run was started with ({}); resume with the same --config and --set values", dir.display(), ck.join("state.json").display());
            tracing::info!("resuming from {} (step {})", ck.display(), st.step);
        }
        None => tracing::info!("--resume {}: no checkpoint yet, starting from step 0", dir.display()),
    }
    Ok(())
}

fn run_recon(cfg: &train::recon::config::ReconConfig, loaded: &Loaded, dir: &Path, resume: bool) -> Result<()> {
    use indicatif::{ProgressBar, ProgressStyle};
    use train::backend::{NAME, Train};
    use train::recon::trainer::{Event, train};
    let resolved = loaded.resolved();
    tracing::info!("backend `{NAME}`, run folder {}", dir.display());
    let bar = ProgressBar::new(cfg.run.steps as u64);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]").unwrap_or_else(|_| ProgressStyle::default_bar()));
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
        Event::Eval { step, set, metrics } => bar.println(format!("step {step} eval {set}: AbsRel {:.4}  δ<1.25 {:.3}  RMSE {:.4} m  rot {:.2}°  trans {:.4} m  AUC@30 {:.3}", metrics.abs_rel, metrics.delta_1_25, metrics.rmse_m, metrics.rot_err_deg, metrics.trans_err_m, metrics.auc30)),
        Event::Checkpoint { dir, .. } => bar.println(format!("checkpoint {}", dir.display())),
    };
    let devs = train::backend::devices(cfg.run.devices);
    if devs.len() > 1 {
        tracing::info!("data parallel over {} devices: {devs:?}", devs.len());
    }
    let model = train::<Train>(cfg, &resolved, dir, resume, None, &devs, &mut on)?;
    bar.finish();
    let st = dir.join("model.safetensors");
    models::vggt::import::export_safetensors(&model, &st)?;
    models::vggt::import::save_burnpack(&model, &dir.join("model.bpk"))?;
    let png = dir.join("metrics.png");
    train::plot::plot_metrics(&dir.join("metrics.jsonl"), &png)?;
    tracing::info!("wrote {} (upstream key names), model.bpk and {}", st.display(), png.display());
    Ok(())
}

fn recon_figure(config: &Path, sets: &[String], runs: &[PathBuf], sample: usize, out: &Path) -> Result<()> {
    use train::backend::{Inner, device};
    use train::recon::{data, figure, trainer};
    let cfg: train::recon::config::ReconConfig = load(config, sets)?.parse()?;
    let root = cfg.data.eval_real.first().context("the config has no data.eval_real root")?;
    let src = data::Source::open(Path::new(root), ::data::frames::Variant::Real)?;
    anyhow::ensure!(sample < src.samples.len(), "--sample {sample}: {root} has {} samples", src.samples.len());
    let base = cfg.data.aug.base_width;
    let hw = (((base as f64 * cfg.data.eval_aspect / 14.0).floor() as usize * 14).max(14), base);
    let mut rng = data::rng_for(0, 0);
    let b = trainer::prepare(data::load_sample(&src, sample, cfg.data.images_per_sample, hw, &cfg.data.aug, false, &mut rng)?, &cfg);
    let s = b.s;
    let truth: Vec<[f32; 12]> = (0..s).map(|v| b.extrinsics[v * 12..][..12].try_into().expect("12")).collect();
    let mut panels = vec![("TRUTH".to_string(), figure::points(&b, &b.depths, &truth))];
    let dev = device::<Inner>();
    for r in runs {
        let mut m = models::vggt::VggtConfig::preset(&cfg.model.preset).context("model.preset")?.init::<Inner>(&dev);
        m.load_checkpoint(&r.join("model.bpk")).with_context(|| format!("loading {}", r.join("model.bpk").display()))?;
        let o = m.forward(trainer::images::<Inner>(&b, &dev));
        let depth: Vec<f32> = o.depth.context("depth head")?.into_data().convert::<f32>().into_vec().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let pose: Vec<f32> = o.pose_enc_list.last().context("camera head")?.clone().into_data().convert::<f32>().into_vec().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let name = r.file_name().map(|n| n.to_string_lossy().to_uppercase().replace('_', " ")).unwrap_or_default();
        panels.push((name, figure::points(&b, &depth, &figure::extrinsics_from_pose(&pose, s))));
    }
    let img = figure::render(&panels, 320, &|img, x, y, t| train::plot::text(img, x, y, t, image::Rgb([0, 0, 0])));
    ::data::atomic::write_with(out, |tmp| img.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| ::data::error::DataError::Image { path: tmp.into(), msg: e.to_string() }))?;
    tracing::info!("wrote {}", out.display());
    Ok(())
}

fn run_bench(what: &str, tokens: &str, frames: usize, torch: Option<&str>) -> Result<()> {
    use train::backend::{Inner, NAME, Train, device};
    let what: Vec<&str> = what.split(',').map(str::trim).collect();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!("machine: {threads} threads; backend `{NAME}`\n");
    if what.contains(&"backend") {
        let dev = device::<Inner>();
        println!("| backend | matmul 1024³ f32 GFLOP/s | ViT block (384-d, 6 heads) | tokens | fwd ms | fwd fused ms | fwd+bwd ms | fwd+bwd fused ms |");
        println!("|---|---|---|---|---|---|---|---|");
        let g = bench::matmul_gflops::<Inner>(&dev, 1024);
        for t in tokens.split(',') {
            let t: usize = t.trim().parse().context("--tokens must be integers")?;
            let f = bench::block_fwd_ms::<Inner>(&dev, t, false);
            let ff = bench::block_fwd_ms::<Inner>(&dev, t, true);
            let b = bench::block_fwd_bwd_ms::<Train>(&dev, t, false);
            let bf = bench::block_fwd_bwd_ms::<Train>(&dev, t, true);
            println!("| {NAME} | {g:.1} | pre-norm, exact GELU | {t} | {f:.0} | {ff:.0} | {b:.0} | {bf:.0} |");
        }
        println!();
    }
    if what.contains(&"dit") {
        bench_dit::bench_dit(torch)?;
    }
    if let Some(l) = what.iter().find_map(|w| w.strip_prefix("dit-2b-memory")) {
        bench_dit::bench_2b_memory(l.trim_start_matches(':').parse().unwrap_or(28))?;
    }
    if what.contains(&"vggt") {
        bench_vggt(torch)?;
    }
    if what.contains(&"recon-step") {
        bench_recon_step(torch)?;
    }
    if what.contains(&"vggt-1b-f32") {
        bench_vggt_1b(false)?;
    }
    if what.contains(&"vggt-1b-bf16") {
        bench_vggt_1b(true)?;
    }
    if what.contains(&"vggt-parts") {
        let dev = device::<Inner>();
        let cfg = models::vggt::VggtConfig::mid();
        let m = cfg.init::<Inner>(&dev);
        println!("| backend | mid VGGT part, 3 × 294×518 | fwd ms |");
        println!("|---|---|---|");
        for (part, ms) in bench::vggt_parts(&m, 3, 294, 518, &dev) {
            println!("| {NAME} | {part} | {ms:.0} |");
        }
        println!();
    }
    if what.contains(&"decode") || what.contains(&"synth") {
        let dir = tempfile::tempdir()?;
        let cfg = data::synth::SynthConfig { frames, ..Default::default() };
        let t0 = std::time::Instant::now();
        let ids = data::synth::generate(dir.path(), &cfg, &|_, _| {})?;
        let synth_s = t0.elapsed().as_secs_f64();
        if what.contains(&"synth") {
            println!("| synthetic world (real flavour, 640×480, 3 views, AV1 + PNG + ground truth) | frames | seconds | episode frames/s | view renders/s |");
            println!("|---|---|---|---|---|");
            println!("| render + encode + write | {frames} | {synth_s:.1} | {:.1} | {:.1} |\n", frames as f64 / synth_s, 3.0 * frames as f64 / synth_s);
        }
        if what.contains(&"decode") {
            let vids: Vec<PathBuf> = ["head", "hand_left", "hand_right"].iter().map(|c| dir.path().join(format!("observations/9001/{}/videos/{c}_color.mp4", ids[0]))).collect();
            let t0 = std::time::Instant::now();
            let mut n = 0;
            for v in &vids {
                n += data::video::decode_each(v, |_, _| true)?;
            }
            let seq = t0.elapsed().as_secs_f64();
            let t0 = std::time::Instant::now();
            let par: usize = std::thread::scope(|s| {
                let hs: Vec<_> = vids.iter().map(|v| s.spawn(move || data::video::decode_each(v, |_, _| true))).collect();
                hs.into_iter().map(|h| h.join().expect("decode thread").unwrap_or(0)).sum()
            });
            let par_s = t0.elapsed().as_secs_f64();
            println!("| AV1 decode to RGB24 (libdav1d via FFmpeg), 640×480 | frames | seconds | frames/s |");
            println!("|---|---|---|---|");
            println!("| 3 streams one after another | {n} | {seq:.2} | {:.0} |", n as f64 / seq);
            println!("| 3 streams in parallel | {par} | {par_s:.2} | {:.0} |\n", par as f64 / par_s);
        }
    }
    Ok(())
}

/// One VGGT benchmark case: name, config, views, H, W, and what the PyTorch twin calls it.
struct VggtCase {
    name: String,
    cfg: models::vggt::VggtConfig,
    shape: (usize, usize, usize),
    torch_arg: String,
}

fn vggt_cases() -> Result<Vec<VggtCase>> {
    use models::vggt::VggtConfig;
    let mut cases = vec![VggtCase { name: "tiny".into(), cfg: VggtConfig::tiny(), shape: (3, 56, 56), torch_arg: "tiny".into() }];
    // Every `vggt_*` fixture under R2E_FIXTURES, at its own input size.
    let root = PathBuf::from(std::env::var("R2E_FIXTURES").unwrap_or_else(|_| "../shared/fixtures".into()));
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root).map(|r| r.flatten().map(|e| e.path()).filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("vggt_"))).collect()).unwrap_or_default();
    dirs.sort();
    for d in dirs {
        let file = d.join("config.json");
        let cfg = VggtConfig::from_reference_file(&file)?;
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&file)?)?;
        let dims: Vec<usize> = j["inputs"]["images"].as_array().and_then(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect()).with_context(|| format!("{}: inputs.images", file.display()))?;
        anyhow::ensure!(dims.len() == 4, "{}: inputs.images must be [S, 3, H, W]", file.display());
        cases.push(VggtCase { name: format!("fixture {}", d.file_name().unwrap_or_default().to_string_lossy()), cfg, shape: (dims[0], dims[2], dims[3]), torch_arg: d.display().to_string() });
    }
    cases.push(VggtCase { name: "mid (384-d, 12 deep)".into(), cfg: VggtConfig::mid(), shape: (3, 294, 518), torch_arg: "mid".into() });
    Ok(cases)
}

/// Run our PyTorch twin (`scripts/torch_vggt.py`) for one case: (fwd ms, fwd+bwd ms).
fn torch_vggt(python: &str, case: &VggtCase) -> Result<(f64, f64)> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_vggt.py");
    let (s, h, w) = case.shape;
    let reps = if h * w > 100_000 { "2" } else { "5" };
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(["--bench", &case.torch_arg, "--views", &s.to_string(), "--h", &h.to_string(), "--w", &w.to_string(), "--reps", reps, "--threads"])
        .arg(std::thread::available_parallelism().map_or(1, |n| n.get()).to_string())
        .output()
        .with_context(|| format!("running {python} {}", script.display()))?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    let j: serde_json::Value = serde_json::from_str(&line).with_context(|| format!("torch twin printed {line:?}"))?;
    Ok((j["fwd_ms"].as_f64().unwrap_or(f64::NAN), j["fwd_bwd_ms"].as_f64().unwrap_or(f64::NAN)))
}

fn bench_vggt(torch: Option<&str>) -> Result<()> {
    use train::backend::{Inner, NAME, Train, device};
    let dev = device::<Inner>();
    // This CPU's FP32 peak: 2 cores × 2 AVX-512 FMA units × 16 lanes × 2 FLOP × 2.6 GHz.
    const PEAK_GFLOPS: f64 = 333.0;
    print!("| backend | config | views × H×W | fwd ms | fwd peak MiB | transformer GFLOP/s (% of {PEAK_GFLOPS:.0}) | fwd+bwd ms | fwd+bwd peak MiB |");
    if torch.is_some() {
        print!(" PyTorch fwd ms | PyTorch fwd+bwd ms | ratio fwd | ratio fwd+bwd |");
    }
    println!();
    println!("|---|---|---|---|---|---|---|---|{}", if torch.is_some() { "---|---|---|---|" } else { "" });
    for case in vggt_cases()? {
        let (s, h, w) = case.shape;
        let m = case.cfg.init::<Inner>(&dev);
        let (f_ms, f_mib) = bench::vggt_forward(&m, s, h, w, &dev);
        drop(m);
        let gf = bench::vggt_transformer_flops(&case.cfg, s, h, w) / (f_ms / 1e3) / 1e9;
        let mt = case.cfg.init::<Train>(&dev);
        let (b_ms, b_mib) = bench::vggt_forward_backward(&mt, s, h, w, &dev);
        drop(mt);
        print!("| {NAME} | {} | {s} × {h}×{w} | {f_ms:.0} | {f_mib:.0} | {gf:.1} ({:.0} %) | {b_ms:.0} | {b_mib:.0} |", case.name, 100.0 * gf / PEAK_GFLOPS);
        if let Some(py) = torch {
            let (tf, tb) = torch_vggt(py, &case)?;
            print!(" {tf:.0} | {tb:.0} | {:.2} | {:.2} |", f_ms / tf, b_ms / tb);
        }
        println!();
    }
    println!();
    Ok(())
}

/// Samples/s and peak memory of one `train recon` step (hybrid loss, AdamW, batch of one
/// 3-view sample), tiny and mid, with the PyTorch twin's step beside it.
fn bench_recon_step(torch: Option<&str>) -> Result<()> {
    use train::backend::{NAME, Train, device};
    let dev = device::<Train>();
    let base: train::recon::config::ReconConfig = load(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml"), &["optim.bf16=false".into()])?.parse()?;
    println!("| backend | config | views × H×W | step ms | samples/s | peak MiB |{}", if torch.is_some() { " PyTorch step ms | burn/PyTorch |" } else { "" });
    println!("|---|---|---|---|---|---|{}", if torch.is_some() { "---|---|" } else { "" });
    for (preset, (s, h, w)) in [("tiny", (3, 168, 224)), ("mid", (3, 294, 518))] {
        let mut cfg = base.clone();
        cfg.model.preset = preset.into();
        let model = train::recon::trainer::build_model::<Train>(&cfg, &dev)?;
        let mut opt = train::recon::trainer::optimizer::<Train>(&cfg);
        let sched = train::optim::Schedule { total: 100, warmup: 0, min_lr: 0.0 };
        let batch = bench::random_recon_batch(1, s, h, w);
        let mut m = Some(model);
        let mut step = || -> Result<()> {
            let (g, _) = train::recon::trainer::micro_step(m.as_ref().expect("model"), &batch, &cfg, &dev)?;
            let (nm, _) = opt.step(&sched, m.take().expect("model"), g);
            m = Some(nm);
            Ok(())
        };
        step()?;
        bench::reset_peak_rss();
        let reps = if h * w > 100_000 { 2 } else { 5 };
        let mut times = vec![];
        for _ in 0..reps {
            let t = std::time::Instant::now();
            step()?;
            times.push(t.elapsed().as_secs_f64());
        }
        let ms = 1e3 * bench::median(times);
        print!("| {NAME} | {preset} | {s} × {h}×{w} | {ms:.0} | {:.2} | {:.0} |", 1e3 / ms, bench::peak_rss_mib());
        if let Some(py) = torch {
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_vggt.py");
            let out = std::process::Command::new(py).arg(&script).args(["--train-step", preset, "--views", &s.to_string(), "--h", &h.to_string(), "--w", &w.to_string(), "--reps", &reps.to_string()]).output()?;
            anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
            let j: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default())?;
            let t = j["step_ms"].as_f64().unwrap_or(f64::NAN);
            print!(" {t:.0} | {:.2} |", ms / t);
        }
        println!();
    }
    println!();
    Ok(())
}

/// Peak memory of one `vggt_1b()` forward on 3 × 294×518 (random weights), f32 or bf16.
fn bench_vggt_1b(bf16: bool) -> Result<()> {
    use train::backend::{Inner, NAME, device};
    let dev = device::<Inner>();
    if bf16 {
        burn::tensor::set_default_dtypes::<Inner>(&dev, burn::tensor::FloatDType::BF16, burn::tensor::IntDType::I32).map_err(|e| anyhow::anyhow!("backend `{NAME}` cannot default to bf16: {e:?}"))?;
    }
    bench::reset_peak_rss();
    let m = models::vggt::VggtConfig::vggt_1b().init::<Inner>(&dev);
    let x = burn::tensor::Tensor::<Inner, 5>::random([1, 3, 3, 294, 518], burn::tensor::Distribution::Uniform(0.0, 1.0), &dev);
    let param_mib = (burn::module::Module::num_params(&m) * if bf16 { 2 } else { 4 }) as f64 / (1024.0 * 1024.0);
    let t0 = std::time::Instant::now();
    let _ = m.forward(x).depth.map(|d| d.into_data());
    println!("| backend | model | dtype | views × H×W | parameters MiB | forward peak RSS MiB | forward s |");
    println!("|---|---|---|---|---|---|---|");
    println!("| {NAME} | vggt_1b | {} | 3 × 294×518 | {param_mib:.0} | {:.0} | {:.1} |\n", if bf16 { "bf16" } else { "f32" }, bench::peak_rss_mib(), t0.elapsed().as_secs_f64());
    Ok(())
}
