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
use crate::cli_run_stages::{
    check_codecs, gen_options, generate_one, load_model, open_source, sources, stage_bar, top_bar,
};
use anyhow::{Context, Result};
use edit::dataset::{Pair, RunConfig, Shard, VideoMode, pairs};
use edit::pipeline::{DemoSummary, Event, Job};
use edit::source::SourceDemo;
use indicatif::{MultiProgress, ProgressBar};
use models::backend::Inner;
use models::videogen::generate::{GenOptions, Generator};
use std::collections::BTreeSet;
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

/// What one source's demos need from the run.
pub struct Ctx<'a> {
    pub cfg: &'a RunConfig,
    pub out: &'a Path,
    pub task: &'a str,
    pub task_name: &'a str,
    /// The video model; `None` in `videogen.mode = "render"`.
    pub generator: Option<Generator<'a, Inner>>,
    pub opts: GenOptions,
    pub done: &'a BTreeSet<usize>,
    pub shard: Shard,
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
    check_codecs(&cfg)?;
    let t = match cfg.videogen.mode {
        VideoMode::Model => Some(load_model(&cfg)?),
        VideoMode::Render => None,
    };
    let opts = gen_options(&cfg, t.as_ref());
    let generator = t.as_ref().map(|t| Generator {
        cfg: &t.model,
        dit: &t.dit,
        codec: &t.codec,
        prompt: t.prompt.clone(),
        model: &t.spec.model,
    });
    let bars = MultiProgress::new();
    let t_src = Instant::now();
    let (root, task, episodes) = sources(&cfg, &a.out, &bars)?;
    let source_s = t_src.elapsed().as_secs_f64();
    let per = cfg.edit.demos_per_source;
    let all = pairs(episodes.len(), per);
    let mine: Vec<&Pair> = all.iter().filter(|p| a.shard.owns(p.index)).collect();
    let done: BTreeSet<usize> =
        edit::dataset::manifest::read_records(&a.out.join("demos"))?.iter().map(|r| r.pair.index).collect();
    let top = bars.insert(0, top_bar(mine.len()));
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
    let job = Job {
        cfg: ecfg,
        src,
        robot,
        out: &work,
        n_demos: per,
        eval_every: 0,
        keep: Some(&keep),
        truth_views: ctx.generator.is_none(),
    };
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
