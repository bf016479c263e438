//! The stages of `infer run` that `cli_run` orders: the sources, their depth, the video model,
//! and one demo's generation and writing.

use crate::cli_run::Ctx;
use crate::cli_run_out::Tally;
use anyhow::{Context, Result};
use data::atomic::Staged;
use edit::dataset::agibot::{DemoSpec, episode_trees, write_demo};
use edit::dataset::manifest::{DemoRecord, entries};
use edit::dataset::{DepthMode, Pair, RunConfig, episode_id};
use edit::pipeline::DemoSummary;
use edit::source::{DepthSource, SourceDemo};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use models::backend::{Inner, device};
use models::videogen::generate::GenOptions;
use models::videogen::load::Trained;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The video model of `videogen.run`, checked against what the config expects of it.
pub fn load_model(cfg: &RunConfig) -> Result<Trained<Inner>> {
    let dev = device::<Inner>();
    let run_dir = PathBuf::from(&cfg.videogen.run);
    let t = models::videogen::load::load_run::<Inner>(&run_dir, &dev)
        .with_context(|| format!("loading the video model from {} (videogen.run)", run_dir.display()))?;
    let v = &cfg.videogen;
    let d = &t.spec.data;
    anyhow::ensure!(
        d.sample_size == v.size && d.chunk == v.chunk && d.n_previous == v.memory_frames,
        "{}: the model was trained at {:?} with chunk {} and {} memory frames; the config asks for {:?}, {}, {} \
         (videogen.size, chunk, memory_frames)",
        run_dir.display(),
        d.sample_size,
        d.chunk,
        d.n_previous,
        v.size,
        v.chunk,
        v.memory_frames
    );
    Ok(t)
}

/// The encoders the run's outputs need, before any work.
pub fn check_codecs(cfg: &RunConfig) -> Result<()> {
    let size = (cfg.videogen.size[1] as u32, cfg.videogen.size[0] as u32);
    Ok(data::video::check_codecs(true, &[cfg.output.codec.pick(size), data::video::VideoCodec::H264])?)
}

/// Sampling as configured, every condition the model was trained with (without a model, in
/// `videogen.mode = "render"`: the configured size, chunk and memory).
pub fn gen_options(cfg: &RunConfig, t: Option<&Trained<Inner>>) -> GenOptions {
    let v = &cfg.videogen;
    let (chunk, n_prev, on) = match t {
        Some(t) => {
            let (d, c) = (&t.spec.data, &t.spec.conditions);
            (d.chunk, d.n_previous, data::vgep::Enabled { traj: c.traj, rays: c.rays, depth: c.depth, canny: c.canny })
        }
        None => (v.chunk, v.memory_frames, data::vgep::Enabled { traj: true, rays: true, depth: true, canny: true }),
    };
    GenOptions {
        size: (v.size[0], v.size[1]),
        chunk,
        n_prev,
        steps: v.steps,
        on,
        off_by_four: false,
        max_frames: None,
        window_depth_range: false,
        seed: v.seed,
    }
}

/// The run's top bar: this shard's demos, elapsed and ETA, the current stage as its message.
pub fn top_bar(n: usize) -> ProgressBar {
    let b = ProgressBar::new(n as u64);
    b.set_style(
        ProgressStyle::with_template(
            "{spinner} run [{bar:30}] {pos}/{len} demos [{elapsed_precise} < {eta_precise}] {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// The source root, task and episodes: the configured release root, or the embedded synthetic
/// world written into `<out>/source/` (complete episodes there are kept).
pub fn sources(cfg: &RunConfig, out: &Path, bars: &MultiProgress) -> Result<(PathBuf, String, Vec<String>)> {
    let (root, task) = if cfg.source.root.is_empty() {
        let s = &cfg.source.synth;
        let root = out.join("source");
        let sc = data::synth::SynthConfig {
            episodes: s.episodes,
            frames: s.frames,
            seed: s.seed,
            width: s.width,
            height: s.height,
            task_id: s.task_id,
            scene_seed: s.scene_seed,
            ..Default::default()
        };
        let bar = bars.add(stage_bar("source", "frames"));
        bar.set_length((s.episodes * s.frames) as u64);
        data::synth::generate(&root, &sc, &|d, _| bar.set_position(d as u64))
            .with_context(|| format!("writing the synthetic source demos into {}", root.display()))?;
        bar.finish_and_clear();
        (root, s.task_id.to_string())
    } else {
        anyhow::ensure!(!cfg.source.task.is_empty(), "source.task (or --task) is needed with a source root");
        (PathBuf::from(&cfg.source.root), cfg.source.task.clone())
    };
    let episodes = if cfg.source.episodes.is_empty() {
        data::agibot::episode_ids(&root, &task).context("listing the source episodes")?
    } else {
        cfg.source.episodes.clone()
    };
    Ok((root, task, episodes))
}

pub fn stage_bar(stage: &str, unit: &str) -> ProgressBar {
    let b = ProgressBar::new(0);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "  {stage:<8} {{bar:30}} {{pos}}/{{len}} {unit} ({{per_sec}}, eta {{eta}}) {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// The source demo with its depth as configured.
pub fn open_source(
    cfg: &RunConfig,
    root: &Path,
    task: &str,
    ep: &str,
    vggt: &mut Option<models::vggt::Vggt<Inner>>,
    conf: f64,
    bars: &MultiProgress,
) -> Result<SourceDemo> {
    let max = (cfg.source.max_frames > 0).then_some(cfg.source.max_frames);
    let given = |d: DepthSource| SourceDemo::open(root, task, ep, &d, max);
    let src = match cfg.depth.mode {
        DepthMode::Truth => given(DepthSource::Truth)?,
        DepthMode::Noisy => given(DepthSource::Noisy { seed: 0 })?,
        DepthMode::Folder => given(DepthSource::Dir(PathBuf::from(&cfg.depth.folder).join(task).join(ep)))?,
        DepthMode::Recon | DepthMode::SensorRecon => {
            let dev = device::<Inner>();
            if vggt.is_none() {
                let w = PathBuf::from(&cfg.depth.weights);
                let vc = models::vggt::VggtConfig::preset(&cfg.depth.preset).with_context(|| {
                    format!("depth.preset must be vggt_1b, mid or tiny, not `{}`", cfg.depth.preset)
                })?;
                let mut m = vc.init::<Inner>(&dev);
                m.load_checkpoint(&w).with_context(|| format!("loading Metric-VGGT from {}", w.display()))?;
                *vggt = Some(m);
            }
            let bar = bars.add(stage_bar("depth", "frames"));
            let s = SourceDemo::reconstruct(
                root,
                task,
                ep,
                vggt.as_ref().expect("loaded above"),
                &dev,
                conf,
                max,
                &|d, n| {
                    bar.set_length(n as u64);
                    bar.set_position(d as u64);
                },
            );
            bar.finish_and_clear();
            if cfg.depth.mode == DepthMode::SensorRecon { s?.with_sensor_head_depth(root)? } else { s? }
        }
    };
    Ok(src)
}

/// `videogen.mode = "render"`: the edited demo's true views (`rgb_truth.npz`, written by the
/// editing with `Job::truth_views`), resized to `size` (rows, columns).
fn truth_views(demo: &Path, size: (usize, usize)) -> Result<Vec<[data::video::RgbFrame; 3]>> {
    let p = demo.join(edit::output::TRUTH_VIEWS);
    let (descr, shape, bytes) = edit::npz::read(&p)?;
    anyhow::ensure!(
        descr == "|u1" && shape.len() == 5 && shape[1] == 3 && shape[4] == 3,
        "{}: arr_0 is {descr} {shape:?}, expected |u1 (T, 3, H, W, 3)",
        p.display()
    );
    let (h, w) = (shape[2], shape[3]);
    let frames = bytes
        .chunks_exact(3 * h * w * 3)
        .map(|t| {
            std::array::from_fn(|c| {
                let mut f = data::video::RgbFrame::new(w as u32, h as u32);
                f.data.copy_from_slice(&t[c * h * w * 3..(c + 1) * h * w * 3]);
                data::transform::resize_rgb(&f, size.1 as u32, size.0 as u32)
            })
        })
        .collect();
    Ok(frames)
}

/// Generate one edited demo's videos and write it (AgiBot-World layout, preview, record).
pub fn generate_one(
    ctx: &Ctx,
    d: &DemoSummary,
    pair: &Pair,
    ep: &str,
    bars: &MultiProgress,
    tally: &mut Tally,
) -> Result<()> {
    let t0 = Instant::now();
    let episode = edit::videogen::open_demo(&d.path)?;
    let frames = match &ctx.generator {
        Some(g) => {
            let bar = bars.add(stage_bar("generate", "chunks"));
            let planar = g.episode(&episode, &ctx.opts, &mut |k, n| {
                bar.set_length(n as u64);
                bar.set_position(k as u64);
            })?;
            bar.finish_and_clear();
            planar.iter().map(|v| std::array::from_fn(|c| data::vgep::to_rgb(&v[c], ctx.opts.size))).collect()
        }
        None => truth_views(&d.path, ctx.opts.size)?,
    };
    let gen_s = t0.elapsed().as_secs_f64();
    tally.add("generate", gen_s, frames.len());
    let t1 = Instant::now();
    let id = episode_id(ep, pair.layout);
    let size = (ctx.opts.size.1 as u32, ctx.opts.size.0 as u32);
    let spec = DemoSpec {
        task: ctx.task,
        episode_id: &id,
        task_name: ctx.task_name,
        fps: ctx.cfg.output.fps,
        codec: ctx.cfg.output.codec.pick(size),
    };
    let agibot = ctx.out.join("agibot");
    let staged = Staged::new(ctx.out, &d.name)?;
    let info = write_demo(staged.path(), &spec, &d.path, &episode, &frames)?;
    let trees = episode_trees(ctx.task, &id).to_vec();
    staged.commit_trees(&agibot, &trees)?;
    crate::cli_run_out::add_task_info(&agibot, ctx.task, info)?;
    if ctx.cfg.output.previews {
        let range = edit::dataset::preview::depth_range(&episode.depth(0)?);
        let p = ctx.out.join("previews").join(format!("{}.mp4", d.name));
        edit::dataset::preview::write_side_by_side(
            &p,
            &frames,
            &mut |t| {
                let df = episode.depth(t)?;
                Ok(std::array::from_fn(|c| edit::dataset::preview::depth_rgb(&df[c], size, range)))
            },
            ctx.cfg.output.fps,
        )?;
    }
    let meta: serde_json::Value = data::atomic::read_json(&d.path.join("meta_info.json"))?;
    let write_s = t1.elapsed().as_secs_f64();
    tally.add("write", write_s, 0);
    let rec = DemoRecord {
        name: d.name.clone(),
        pair: pair.clone(),
        source: meta["source"].as_str().unwrap_or_default().to_string(),
        candidate: meta["candidate"].as_u64().unwrap_or(0),
        task: ctx.task.into(),
        episode_id: id,
        frames: frames.len(),
        seconds: BTreeMap::from([("generate".to_string(), gen_s), ("write".to_string(), write_s)]),
        files: entries(&agibot, &trees)?,
    };
    data::atomic::write_json(&ctx.out.join("demos").join(format!("{}.json", d.name)), &rec)?;
    Ok(())
}
