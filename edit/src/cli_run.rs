//! `infer run`: source demonstrations → depth → edited layouts → generated videos → datasets, in
//! one command, sharded (`--shard i/n`) and resumable (`--resume`). The library parts are in
//! `edit::dataset`; this file holds the order of work, progress and the run's record.
//!
//! Output (`--out DIR`, one per shard):
//! - `config.resolved.toml`, `edit.resolved.toml`, `shard.json` — what the run is (a resume
//!   must match them);
//! - `source/` — the embedded synthetic source demos, when the config names no source root;
//! - `work/edit/<source>/<demo>/` — the edited demos (authors' format; kept, reused on resume);
//! - `agibot/` — every generated demo in the AgiBot-World raw layout;
//! - `demos/<demo>.json` — per finished demo its record (written last: a demo without one is
//!   redone), `previews/<demo>.mp4` — generated views over their depth condition;
//! - `manifest.json`, `contact_sheet.png`, `summary.json`, `lerobot_v3/` — rebuilt at the end.
//!
//! Stages stream: each edited demo goes to video generation as soon as it is written (on a CPU
//! the two share the cores, so they alternate instead of overlapping).

use crate::cli_run_out::{Finish, Tally, finish};
use anyhow::{Context, Result};
use data::atomic::Staged;
use edit::dataset::agibot::{DemoSpec, episode_trees, write_demo};
use edit::dataset::manifest::{DemoRecord, entries};
use edit::dataset::{DepthMode, Pair, RunConfig, Shard, episode_id, pairs};
use edit::pipeline::{DemoSummary, Event, Job};
use edit::source::{DepthSource, SourceDemo};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use models::backend::{Inner, device};
use models::videogen::generate::{GenOptions, Generator};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Run config (TOML, `extends` allowed), e.g. configs/infer/synth_world.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Override config keys: `--set videogen.steps=4` (TOML values).
    #[arg(long = "set")]
    pub sets: Vec<String>,
    /// An AgiBot-World root with the source demos (overrides `source.root`).
    #[arg(long)]
    pub source: Option<PathBuf>,
    /// Task id of the sources (overrides `source.task`).
    #[arg(long)]
    pub task: Option<String>,
    /// Source episode ids, comma-separated (overrides `source.episodes`).
    #[arg(long, value_delimiter = ',')]
    pub episodes: Vec<String>,
    #[arg(long)]
    pub out: PathBuf,
    /// Generated demos per source episode (overrides `edit.demos_per_source`).
    #[arg(long)]
    pub num: Option<usize>,
    /// Make only the (source, layout) pairs of shard i of n (`infer merge` joins the parts).
    #[arg(long, default_value = "0/1")]
    pub shard: Shard,
    /// Finish an interrupted run in --out: finished demos are kept, half-written ones redone.
    #[arg(long)]
    pub resume: bool,
}

fn quoted(s: &str) -> String {
    toml::Value::String(s.into()).to_string()
}

/// The config with the command line's overrides as `--set`s (so the resolved file holds them).
fn load_config(a: &RunArgs) -> Result<(RunConfig, data::config::Loaded)> {
    let mut sets = a.sets.clone();
    if let Some(s) = &a.source {
        let abs = std::path::absolute(s).unwrap_or(s.clone());
        sets.push(format!("source.root={}", quoted(&abs.display().to_string())));
    }
    if let Some(t) = &a.task {
        sets.push(format!("source.task={}", quoted(t)));
    }
    if !a.episodes.is_empty() {
        let list: Vec<String> = a.episodes.iter().map(|e| quoted(e)).collect();
        sets.push(format!("source.episodes=[{}]", list.join(", ")));
    }
    if let Some(n) = a.num {
        sets.push(format!("edit.demos_per_source={n}"));
    }
    Ok(RunConfig::load(&a.config, &sets)?)
}

/// Refuse to mix two runs in one folder; on `--resume`, insist on the same recipe and shard.
fn prepare_out(a: &RunArgs, resolved: &[(&str, String)]) -> Result<()> {
    let marker = a.out.join("config.resolved.toml");
    let body = |s: &str| s.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n");
    if marker.exists() {
        anyhow::ensure!(
            a.resume,
            "{} holds a run already: pass --resume to finish it, or choose another --out",
            a.out.display()
        );
        for (name, text) in resolved {
            let p = a.out.join(name);
            let old = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            anyhow::ensure!(
                body(&old) == body(text),
                "{} was written with another config: resume with the same config (and --set/--num), or use \
                 another --out",
                p.display()
            );
        }
        let sp = a.out.join("shard.json");
        let old: Shard = data::atomic::read_json(&sp)?;
        anyhow::ensure!(
            old == a.shard,
            "{} is shard {}/{}, not {}/{}",
            sp.display(),
            old.index,
            old.count,
            a.shard.index,
            a.shard.count
        );
    } else if a.out.is_dir() && std::fs::read_dir(&a.out)?.next().is_some() {
        anyhow::bail!("{} is not empty and holds no `infer run`: choose a new --out", a.out.display());
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for (name, text) in resolved {
        data::atomic::write_bytes(&a.out.join(name), text.as_bytes())?;
    }
    data::atomic::write_json(&a.out.join("shard.json"), &a.shard)?;
    Ok(())
}

/// The source root, task and episodes: the configured release root, or the embedded synthetic
/// world written into `<out>/source/` (complete episodes there are kept).
fn sources(cfg: &RunConfig, out: &Path, bars: &MultiProgress) -> Result<(PathBuf, String, Vec<String>)> {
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
        let dir = root.join("observations").join(&task);
        let mut v: Vec<String> = std::fs::read_dir(&dir)
            .with_context(|| format!("listing the source episodes in {}", dir.display()))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        anyhow::ensure!(!v.is_empty(), "no source episode in {}", dir.display());
        v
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
fn open_source(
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

/// What one source's demos need from the run.
struct Ctx<'a> {
    cfg: &'a RunConfig,
    out: &'a Path,
    task: &'a str,
    task_name: &'a str,
    generator: Generator<'a, Inner>,
    opts: GenOptions,
    done: &'a BTreeSet<usize>,
    shard: Shard,
}

pub fn run(a: RunArgs) -> Result<()> {
    let t_run = Instant::now();
    let (cfg, loaded) = load_config(&a)?;
    let edit_path = PathBuf::from(&cfg.edit.config);
    let edit_loaded = data::config::load(&edit_path, &[])?;
    let ecfg: edit::config::EditConfig = edit_loaded.parse()?;
    ecfg.validate().map_err(|e| anyhow::anyhow!("{}: {e}", edit_path.display()))?;
    prepare_out(&a, &[("config.resolved.toml", loaded.resolved()), ("edit.resolved.toml", edit_loaded.resolved())])?;
    let robot = edit::robot::RobotModel::load(&ecfg.robot, edit_path.parent().unwrap_or(Path::new(".")))?;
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
    let size = (v.size[0], v.size[1]);
    let codec = cfg.output.codec.pick((size.1 as u32, size.0 as u32));
    data::video::check_codecs(true, &[codec, data::video::VideoCodec::H264])?;
    let c = &t.spec.conditions;
    let opts = GenOptions {
        size,
        chunk: d.chunk,
        n_prev: d.n_previous,
        steps: v.steps,
        on: data::vgep::Enabled { traj: c.traj, rays: c.rays, depth: c.depth, canny: c.canny },
        off_by_four: false,
        max_frames: None,
        window_depth_range: false,
        seed: v.seed,
    };
    let generator =
        Generator { cfg: &t.model, dit: &t.dit, codec: &t.codec, prompt: t.prompt.clone(), model: &t.spec.model };
    let bars = MultiProgress::new();
    let t_src = Instant::now();
    let (root, task, episodes) = sources(&cfg, &a.out, &bars)?;
    let source_s = t_src.elapsed().as_secs_f64();
    let per = cfg.edit.demos_per_source;
    let all = pairs(episodes.len(), per);
    let mine: Vec<&Pair> = all.iter().filter(|p| a.shard.owns(p.index)).collect();
    let done: BTreeSet<usize> =
        edit::dataset::manifest::read_records(&a.out.join("demos"))?.iter().map(|r| r.pair.index).collect();
    let top = bars.insert(0, ProgressBar::new(mine.len() as u64));
    top.set_style(
        ProgressStyle::with_template(
            "{spinner} run [{bar:30}] {pos}/{len} demos [{elapsed_precise} < {eta_precise}] {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    top.set_position(mine.iter().filter(|p| done.contains(&p.index)).count() as u64);
    let task_name = ecfg.task_name.clone();
    let ctx = Ctx {
        cfg: &cfg,
        out: &a.out,
        task: &task,
        task_name: &task_name,
        generator,
        opts,
        done: &done,
        shard: a.shard,
    };
    let mut tally = Tally::default();
    tally.add("source", source_s, 0);
    let mut vggt = None;
    let mut shortfalls = vec![];
    for (s, ep) in episodes.iter().enumerate() {
        let todo: Vec<&&Pair> = mine.iter().filter(|p| p.source == s && !done.contains(&p.index)).collect();
        if todo.is_empty() {
            continue;
        }
        top.set_message(format!("source {}/{} ({task}/{ep}): depth", s + 1, episodes.len()));
        let t0 = Instant::now();
        let src = open_source(&cfg, &root, &task, ep, &mut vggt, ecfg.confidence_thres, &bars)
            .with_context(|| format!("source {task}/{ep}: reading it with depth `{:?}`", cfg.depth.mode))?;
        tally.add("depth", t0.elapsed().as_secs_f64(), 0);
        let made = edit_and_generate(&ctx, &src, s, ep, &ecfg, &robot, &bars, &top, &mut tally)?;
        if made < per {
            shortfalls.push(format!("{task}/{ep}: {made} of {per} layouts feasible"));
        }
    }
    top.finish_and_clear();
    let f = Finish { cfg: &cfg, out: &a.out, shard: a.shard, total_pairs: all.len() };
    finish(&f, &mut tally, t_run.elapsed().as_secs_f64())?;
    anyhow::ensure!(
        shortfalls.is_empty(),
        "not every source gave its demos (the dataset holds the ones made): {}; widen generation.trans_range / \
         rot_range or the relax thresholds of {}",
        shortfalls.join("; "),
        edit_path.display()
    );
    Ok(())
}

/// Edit source `s` and generate each of this shard's demos as soon as it is edited; returns
/// how many layouts the source gave (all shards counted).
fn edit_and_generate(
    ctx: &Ctx,
    src: &SourceDemo,
    s: usize,
    ep: &str,
    ecfg: &edit::config::EditConfig,
    robot: &edit::robot::RobotModel,
    bars: &MultiProgress,
    top: &ProgressBar,
    tally: &mut Tally,
) -> Result<usize> {
    let per = ctx.cfg.edit.demos_per_source;
    let work = edit::dataset::work_dir(ctx.out).join("edit").join(&src.name);
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let keep = |k: usize| {
        let i = s * per + k;
        ctx.shard.owns(i) && !ctx.done.contains(&i)
    };
    let frames_bar = bars.add(stage_bar("edit", "frames"));
    let on = |e: Event| match e {
        Event::Demo { frames, .. } => {
            frames_bar.reset();
            frames_bar.set_length(frames as u64);
        }
        Event::Frames { done, .. } => frames_bar.set_position(done as u64),
        Event::Stage(_) => {}
    };
    let job = Job { cfg: ecfg, src, robot, out: &work, n_demos: per, eval_every: 0, keep: Some(&keep) };
    let t0 = Instant::now();
    let mut inside = 0.0;
    let mut edited_frames = 0usize;
    let summary = edit::pipeline::run_streaming(&job, &on, &mut |d: &DemoSummary| {
        let t = Instant::now();
        let k: usize = d.name.rsplit('_').next().and_then(|x| x.parse().ok()).unwrap_or(usize::MAX);
        let pair = Pair { index: s * per + k, source: s, layout: k };
        if !keep(k) {
            return Ok(());
        }
        if !d.resumed {
            edited_frames += d.frames;
        }
        top.set_message(format!("{}: generating", d.name));
        generate_one(ctx, d, &pair, ep, bars, tally)
            .map_err(|e| edit::EditError::Failed(format!("{}: {e:#}", d.name)))?;
        top.inc(1);
        inside += t.elapsed().as_secs_f64();
        Ok(())
    })
    .with_context(|| format!("editing source {}", src.name))?;
    frames_bar.finish_and_clear();
    tally.add("edit", t0.elapsed().as_secs_f64() - inside, edited_frames);
    tally.rejections(&summary);
    Ok(summary.accepted)
}

/// Generate one edited demo's videos and write it (AgiBot-World layout, preview, record).
fn generate_one(
    ctx: &Ctx,
    d: &DemoSummary,
    pair: &Pair,
    ep: &str,
    bars: &MultiProgress,
    tally: &mut Tally,
) -> Result<()> {
    let t0 = Instant::now();
    let episode = edit::videogen::open_demo(&d.path)?;
    let bar = bars.add(stage_bar("generate", "chunks"));
    let planar = ctx.generator.episode(&episode, &ctx.opts, &mut |k, n| {
        bar.set_length(n as u64);
        bar.set_position(k as u64);
    })?;
    bar.finish_and_clear();
    let frames: Vec<[data::video::RgbFrame; 3]> =
        planar.iter().map(|v| std::array::from_fn(|c| data::vgep::to_rgb(&v[c], ctx.opts.size))).collect();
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
