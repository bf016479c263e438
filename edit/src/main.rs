//! `infer`: the data-generation binary: `infer synth` (the synthetic tabletop world), `infer
//! frames` (export to Metric-VGGT frame folders), `infer recon` (Metric-VGGT reconstruction),
//! `infer annotate` (depth and Canny annotation of AgiBot-World episodes), `infer edit`
//! (depth-reliable spatial editing) and `infer videogen` (video generation with a trained
//! model). The backend is the one this package's feature picks (`models::backend`); no
//! training code is linked.

mod cli_edit;
mod cli_lerobot;
mod cli_policy;
mod cli_reproduce;
mod cli_run;
mod cli_run_out;
mod cli_run_stages;
mod cli_videogen;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use data::synth::{Flavor, ParamLayout, SynthConfig};
use data::video::VideoCodec;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "infer",
    about = "r2e2r data generation: synthetic episodes, reconstruction, editing, video generation"
)]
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
        /// One fixed workspace: every episode in the scene of this seed (table, light, objects),
        /// only the mug and basket placed per episode. Without it every episode draws a scene.
        #[arg(long)]
        scene_seed: Option<u64>,
    },
    /// Metric-VGGT reconstruction: depth (PNG mm + .npy), confidence, cameras (JSON) and a
    /// confidence-filtered coloured point cloud (PLY) per multi-view frame.
    Recon {
        /// Checkpoint: .safetensors, .pt, .pth or .bpk.
        #[arg(long)]
        weights: PathBuf,
        /// Network size: vggt_1b, mid or tiny.
        #[arg(long, default_value = "vggt_1b")]
        preset: String,
        /// Images seen together as one scene (e.g. head, hand_left, hand_right).
        #[arg(long, num_args = 1.., conflicts_with = "episode")]
        images: Vec<PathBuf>,
        /// An AgiBot-World episode folder `<root>/observations/<task>/<episode>`.
        #[arg(long, requires = "frames")]
        episode: Option<PathBuf>,
        /// Frame indices of the episode, comma-separated.
        #[arg(long, value_delimiter = ',')]
        frames: Vec<usize>,
        #[arg(long)]
        out: PathBuf,
        /// Drop points below this confidence percentile (the authors' `confidence_thres`).
        #[arg(long, default_value_t = 50.0)]
        conf_percentile: f64,
        /// Unproject with the episode's calibrated intrinsics instead of the predicted ones.
        #[arg(long)]
        known_intrinsics: bool,
        /// bf16 weights and activations (backends that support bf16; on flex with AVX-512 BF16 about
        /// 1.5× faster than f32 for vggt_1b, without it slower than f32).
        #[arg(long)]
        bf16: bool,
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
        /// Real flavour: write the true geometry (clean head depth, exact camera poses) instead
        /// of the sensor's, for held-out evaluation against ground truth.
        #[arg(long)]
        truth: bool,
    },
    /// Depth-reliable spatial editing: from one source demo, N demos with new object layouts,
    /// planned trajectories, corrected robot pose and the depth/Canny conditions, in the
    /// authors' folder format; prints where the time went.
    Edit(cli_edit::EditArgs),
    /// Generate the videos of edited demos with a trained video model (chunk by chunk, four
    /// memory frames); or of AgiBot-World episodes, measured against their true frames.
    Videogen(cli_videogen::VideogenArgs),
    /// The main job: source demos → depth → N edited layouts each → generated videos → the
    /// AgiBot-World layout and a LeRobot dataset, with a manifest, previews and a summary;
    /// `--shard i/n` splits the work, `--resume` finishes an interrupted run.
    Run(cli_run::RunArgs),
    /// AgiBot-World episodes → a LeRobot dataset (v3.0 or v2.1), optionally resized.
    ToLerobot(cli_lerobot::ToLerobotArgs),
    /// A trained policy (`train policy`) in closed loop in the synthetic world: success rate
    /// over fixed evaluation layouts with its 95 % interval, and videos.
    PolicyEval(cli_policy::PolicyEvalArgs),
    /// One command per results table: runs (or resumes) the study's commands with fixed seeds
    /// into a cache outside the clone and writes its table as Markdown + CSV + PNG under
    /// docs/results/. Needs the `train` binary built next to this one.
    Reproduce(cli_reproduce::ReproduceArgs),
    /// Join the shards of one `infer run` into one dataset (global order, checksums verified).
    Merge(cli_run_out::MergeArgs),
    /// Annotate AgiBot-World episodes for video-model training as the authors do: Metric-VGGT
    /// depth (`{view}_depth_ori/`, mm), its Canny (`{view}_depth_canny/`) and extrinsics relative
    /// to the head (`{view}_extrinsic.npy`). Complete episodes are kept.
    Annotate {
        #[arg(long)]
        weights: PathBuf,
        #[arg(long, default_value = "vggt_1b")]
        preset: String,
        #[arg(long)]
        root: PathBuf,
        #[arg(long)]
        task: String,
        /// Episode ids; every episode of the task when omitted.
        #[arg(long, value_delimiter = ',')]
        episodes: Vec<String>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        max_frames: Option<usize>,
    },
}

impl Cmd {
    /// What the command decodes (AV1, the release codec) and encodes, checked at its start.
    fn codecs(&self) -> (bool, Vec<VideoCodec>) {
        match self {
            Cmd::Synth { flavor: Flavor::Real, .. } => (false, vec![VideoCodec::Av1]),
            Cmd::Synth { .. } => (false, vec![VideoCodec::Hevc]),
            Cmd::Recon { episode, .. } => (episode.is_some(), vec![]),
            Cmd::Frames { flavor, .. } => (*flavor == Flavor::Real, vec![]),
            Cmd::Edit(_) | Cmd::Videogen(_) => (true, vec![VideoCodec::Av1]),
            Cmd::Annotate { .. } => (true, vec![]),
            Cmd::Reproduce(_) => (false, vec![]),
            Cmd::Run(_) | Cmd::Merge(_) | Cmd::PolicyEval(_) | Cmd::ToLerobot(_) => (true, vec![VideoCodec::H264]),
        }
    }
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
    let cmd = Cli::parse().cmd;
    let (decode_av1, encode) = cmd.codecs();
    data::video::check_codecs(decode_av1, &encode)?;
    match cmd {
        Cmd::Synth {
            out,
            episodes,
            flavor,
            seed,
            frames,
            width,
            height,
            task_id,
            with_cup,
            param_layout,
            scene_seed,
        } => {
            let param_layout = match param_layout.as_str() {
                "alpha" => ParamLayout::Alpha,
                "beta" => ParamLayout::Beta,
                o => anyhow::bail!("--param-layout must be alpha or beta, not `{o}`"),
            };
            anyhow::ensure!(frames >= 60, "--frames must be at least 60 (the scripted demo needs its phases)");
            anyhow::ensure!(
                width >= 64 && height >= 64 && width % 2 == 0 && height % 2 == 0,
                "--width/--height must be even and at least 64 (AV1 encoder limits)"
            );
            let cfg = SynthConfig {
                flavor,
                episodes,
                frames,
                seed,
                width,
                height,
                task_id,
                with_cup,
                param_layout,
                scene_seed,
            };
            let bar = ProgressBar::new((episodes * frames) as u64);
            bar.set_style(
                ProgressStyle::with_template("{spinner} synth [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            let t0 = std::time::Instant::now();
            let ids = data::synth::generate(&out, &cfg, &|d, _| bar.set_position(d as u64))
                .with_context(|| format!("writing synthetic episodes into {}", out.display()))?;
            bar.finish_and_clear();
            let secs = t0.elapsed().as_secs_f64();
            tracing::info!(
                "wrote {} {:?} episode(s) to {} in {:.1} s ({:.1} frames/s, 3 views each): {}",
                ids.len(),
                flavor,
                out.display(),
                secs,
                (episodes * frames) as f64 / secs,
                ids.join(", ")
            );
        }
        Cmd::Recon { weights, preset, images, episode, frames, out, conf_percentile, known_intrinsics, bf16 } => {
            run_recon(
                &weights,
                &preset,
                &images,
                episode.as_deref(),
                &frames,
                &out,
                conf_percentile,
                known_intrinsics,
                bf16,
            )?;
        }
        Cmd::Frames { from, flavor, out, every, truth } => {
            let n = data::synth::export::export_frames_with(&from, flavor, &out, every, truth)
                .with_context(|| format!("exporting {} into frame folders", from.display()))?;
            tracing::info!("wrote {n} frame-folder samples to {}", out.display());
        }
        Cmd::Edit(a) => cli_edit::run(a)?,
        Cmd::Videogen(a) => cli_videogen::run(a)?,
        Cmd::Run(a) => cli_run::run(a)?,
        Cmd::Merge(a) => cli_run_out::merge(a)?,
        Cmd::PolicyEval(a) => cli_policy::run(a)?,
        Cmd::Reproduce(a) => cli_reproduce::run(a)?,
        Cmd::ToLerobot(a) => cli_lerobot::run(a)?,
        Cmd::Annotate { weights, preset, root, task, episodes, out, max_frames } => {
            use models::backend::{Inner, device};
            let cfg = models::vggt::VggtConfig::preset(&preset)
                .with_context(|| format!("--preset must be vggt_1b, mid or tiny, not `{preset}`"))?;
            let dev = device::<Inner>();
            let mut model = cfg.init::<Inner>(&dev);
            model.load_checkpoint(&weights).with_context(|| format!("loading {}", weights.display()))?;
            let eps = if episodes.is_empty() { data::agibot::episode_ids(&root, &task)? } else { episodes };
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} annotate {msg} [{bar:30}] {pos}/{len} frames ({per_sec}, eta {eta})",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            for ep in &eps {
                bar.set_message(ep.clone());
                let d = edit::annotate::annotate(&root, &task, ep, &model, &dev, &out, max_frames, &|k, n| {
                    bar.set_length(n as u64);
                    bar.set_position(k as u64);
                })
                .with_context(|| format!("annotating {task}/{ep}"))?;
                tracing::info!("{}", d.display());
            }
            bar.finish_and_clear();
        }
    }
    Ok(())
}

fn run_recon(
    weights: &std::path::Path,
    preset: &str,
    images: &[PathBuf],
    episode: Option<&std::path::Path>,
    frames: &[usize],
    out: &std::path::Path,
    conf_percentile: f64,
    known: bool,
    bf16: bool,
) -> Result<()> {
    use models::backend::{Inner, device};
    use models::vggt::VggtConfig;
    let Some(cfg) = VggtConfig::preset(preset) else {
        anyhow::bail!("--preset must be vggt_1b, mid or tiny, not `{preset}`")
    };
    let dev = device::<Inner>();
    if bf16 {
        // Must precede every tensor on the device: all tensors created from here on are bf16.
        burn::tensor::set_default_dtypes::<Inner>(&dev, burn::tensor::FloatDType::BF16, burn::tensor::IntDType::I32)
            .map_err(|e| {
                anyhow::anyhow!("--bf16: backend `{}` cannot default to bf16: {e:?}", models::backend::NAME)
            })?;
    }
    let mut model = cfg.init::<Inner>(&dev);
    model.load_checkpoint(weights).with_context(|| format!("loading {}", weights.display()))?;
    if bf16 {
        // Checkpoints keep their own dtype on load (f32 here).
        model = model.cast(burn::tensor::FloatDType::BF16);
    }
    let opt = edit::recon::ReconOptions { conf_percentile };
    // Scenes: (output folder name, images, view names, known intrinsics).
    let mut scenes: Vec<(String, Vec<data::video::RgbFrame>, Vec<String>, Option<Vec<data::geom::Intrinsics>>)> =
        vec![];
    if let Some(ep_dir) = episode {
        let comps: Vec<String> = ep_dir.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
        anyhow::ensure!(
            comps.len() >= 3 && comps[comps.len() - 3] == "observations",
            "--episode must be <root>/observations/<task>/<episode>, got {}",
            ep_dir.display()
        );
        let root: PathBuf = ep_dir.ancestors().nth(3).map(PathBuf::from).unwrap_or_default();
        let ep = data::agibot::RawEpisode::open(&root, &comps[comps.len() - 2], &comps[comps.len() - 1])?;
        let views: Vec<Vec<data::video::RgbFrame>> =
            (0..3).map(|c| ep.frames(c, frames)).collect::<data::Result<_>>()?;
        for (k, f) in frames.iter().enumerate() {
            scenes.push((
                format!("{f:06}"),
                (0..3).map(|c| views[c][k].clone()).collect(),
                data::camera::CAMERAS.iter().map(|s| s.to_string()).collect(),
                known.then(|| ep.intrinsics.to_vec()),
            ));
        }
    } else {
        anyhow::ensure!(!images.is_empty(), "give --images A B C or --episode DIR --frames LIST");
        anyhow::ensure!(!known, "--known-intrinsics needs --episode (images carry no calibration)");
        let mut imgs = vec![];
        for p in images {
            let im = image::open(p).with_context(|| format!("reading {}", p.display()))?.to_rgb8();
            imgs.push(data::video::RgbFrame { width: im.width(), height: im.height(), data: im.into_raw() });
        }
        let names = images
            .iter()
            .map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default())
            .collect();
        scenes.push(("scene".into(), imgs, names, None));
    }
    let bar = ProgressBar::new(scenes.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} recon [{bar:40}] {pos}/{len} frames ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    for (name, imgs, views, k) in &scenes {
        let r = edit::recon::reconstruct(&model, imgs, k.as_deref(), &dev);
        let n = edit::recon::write_recon(&out.join(name), &r, views, &opt)?;
        tracing::info!("{name}: {} views at {}x{}, {n} points kept", views.len(), r.depth[0].width, r.depth[0].height);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(())
}
