//! The end of `infer run` and all of `infer merge`: the manifest, the contact sheet, the LeRobot
//! dataset and the run summary, from the finished demos' records.

use crate::cli_run_stages::stage_bar;
use anyhow::{Context, Result};
use edit::dataset::manifest::{DemoRecord, read_records, verify};
use edit::dataset::{Format, RunConfig, Shard};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Seconds and frames per stage, and what the editing rejected.
#[derive(Default)]
pub struct Tally {
    pub stages: BTreeMap<String, (f64, usize)>,
    pub rejections: edit::layout::Rejections,
    pub failed_plans: Vec<String>,
    pub new_demos: usize,
}

impl Tally {
    pub fn add(&mut self, stage: &str, secs: f64, frames: usize) {
        let e = self.stages.entry(stage.into()).or_default();
        e.0 += secs;
        e.1 += frames;
        if stage == "write" {
            self.new_demos += 1;
        }
    }
    pub fn rejections(&mut self, s: &edit::pipeline::Summary) {
        let (r, o) = (&mut self.rejections, &s.rejections);
        r.checked += o.checked;
        r.ik += o.ik;
        r.overlap += o.overlap;
        r.order += o.order;
        self.failed_plans.extend(s.failed_plans.iter().cloned());
    }
}

pub struct Finish<'a> {
    pub cfg: &'a RunConfig,
    pub out: &'a Path,
    pub shard: Shard,
    pub total_pairs: usize,
}

/// Insert (or replace) one episode's entry of `task_info/task_<task>.json` under `root`.
pub fn add_task_info(root: &Path, task: &str, info: data::task_info::EpisodeTaskInfo) -> Result<()> {
    let p = root.join(format!("task_info/task_{task}.json"));
    let mut all = if p.exists() { data::task_info::read_task_file(&p)? } else { vec![] };
    all.retain(|e| e.episode_key() != info.episode_key());
    all.push(info);
    all.sort_by_key(|e| e.episode_key());
    data::task_info::write_task_file(&p, &all)?;
    Ok(())
}

/// First and middle frame of each view of a finished demo.
fn sheet_row(root: &Path, r: &DemoRecord) -> Result<[data::video::RgbFrame; 6]> {
    let ep = data::agibot::RawEpisode::open(root, &r.task, &r.episode_id)?;
    let idx = [0, ep.n_frames / 2];
    let mut v = vec![vec![]; 3];
    for (c, o) in v.iter_mut().enumerate() {
        *o = ep.frames(c, &idx)?;
    }
    Ok([v[0][0].clone(), v[1][0].clone(), v[2][0].clone(), v[0][1].clone(), v[1][1].clone(), v[2][1].clone()])
}

/// Manifest, contact sheet, LeRobot dataset, summary.
pub fn finish(f: &Finish, tally: &mut Tally, wall_s: f64) -> Result<()> {
    let records = read_records(&f.out.join("demos"))?;
    let agibot = f.out.join("agibot");
    let manifest = json!({
        "shard": f.shard,
        "total_pairs": f.total_pairs,
        "demos": records,
    });
    data::atomic::write_json(&f.out.join("manifest.json"), &manifest)?;
    if records.is_empty() {
        tracing::warn!("no demo finished: nothing to put into a dataset");
        return summary(f, tally, &records, wall_s);
    }
    let rows: Vec<_> = records.iter().map(|r| sheet_row(&agibot, r)).collect::<Result<_>>()?;
    if let Some(img) = edit::dataset::preview::contact_sheet(&rows) {
        let p = f.out.join("contact_sheet.png");
        data::atomic::write_with(&p, |tmp| {
            img.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| data::DataError::image(tmp, e))
        })?;
    }
    let t = std::time::Instant::now();
    use edit::dataset::lerobot::{Build, Version, build};
    let mut dests = vec![];
    for (fmt, dir, v) in
        [(Format::LerobotV3, "lerobot_v3", Version::V30), (Format::LerobotV21, "lerobot_v21", Version::V21)]
    {
        if f.cfg.output.formats.contains(&fmt) {
            dests.push((f.out.join(dir), v));
        }
    }
    if !dests.is_empty() {
        let bar = stage_bar("lerobot", "demos");
        let o = &f.cfg.output;
        let with_root: Vec<edit::dataset::lerobot::Episode> = records
            .iter()
            .map(|r| edit::dataset::lerobot::Episode { root: &agibot, task: &r.task, episode: &r.episode_id })
            .collect();
        let codec = match o.codec {
            edit::dataset::CodecChoice::Auto => None,
            c => Some(c.pick((64, 64))),
        };
        let b = Build { fps: o.fps, robot_type: &o.robot_type, codec, task_text: &o.task_text, resize: None };
        build(&dests, &with_root, &b, &|k, n| {
            bar.set_length(n as u64);
            bar.set_position(k as u64);
        })?;
        bar.finish_and_clear();
    }
    tally.add("dataset", t.elapsed().as_secs_f64(), 0);
    summary(f, tally, &records, wall_s)
}

fn summary(f: &Finish, tally: &Tally, records: &[DemoRecord], wall_s: f64) -> Result<()> {
    let mb = |p: PathBuf| data::atomic::tree_bytes(&p) as f64 / 1e6;
    let bytes = json!({
        "agibot_mb": mb(f.out.join("agibot")),
        "lerobot_v3_mb": mb(f.out.join("lerobot_v3")),
        "lerobot_v21_mb": mb(f.out.join("lerobot_v21")),
        "previews_mb": mb(f.out.join("previews")),
        "edited_demos_mb": mb(f.out.join("work")),
    });
    let r = &tally.rejections;
    let new = tally.new_demos;
    println!(
        "demos: {} finished in {} ({new} made now, {} kept from an earlier run), shard {}/{} of {} pairs",
        records.len(),
        f.out.display(),
        records.len().saturating_sub(new),
        f.shard.index,
        f.shard.count,
        f.total_pairs
    );
    println!(
        "layouts checked {}: rejected {} out of IK reach, {} overlapping, {} in the wrong order; {} plans failed",
        r.checked,
        r.ik,
        r.overlap,
        r.order,
        tally.failed_plans.len()
    );
    println!("\n| stage | seconds | s per new demo | frames/s |\n|---|---|---|---|");
    // Pipeline order first, then anything else (merge's per-shard sums).
    const ORDER: [&str; 6] = ["source", "depth", "edit", "generate", "write", "dataset"];
    let mut keys: Vec<&String> = ORDER.iter().filter_map(|o| tally.stages.keys().find(|k| k == o)).collect();
    keys.extend(tally.stages.keys().filter(|k| !ORDER.contains(&k.as_str())));
    for k in keys {
        let (s, n) = &tally.stages[k];
        let per = if new > 0 { format!("{:.2}", s / new as f64) } else { "–".into() };
        let fps = if *n > 0 && *s > 0.0 { format!("{:.1}", *n as f64 / s) } else { "–".into() };
        println!("| {k} | {s:.1} | {per} | {fps} |");
    }
    println!("| total (wall) | {wall_s:.1} | | |");
    println!(
        "\nwritten: AgiBot-World layout {:.1} MB, LeRobot v3.0 {:.1} MB, v2.1 {:.1} MB, previews {:.1} MB (edited \
         demos {:.1} MB)",
        bytes["agibot_mb"].as_f64().unwrap_or(0.0),
        bytes["lerobot_v3_mb"].as_f64().unwrap_or(0.0),
        bytes["lerobot_v21_mb"].as_f64().unwrap_or(0.0),
        bytes["previews_mb"].as_f64().unwrap_or(0.0),
        bytes["edited_demos_mb"].as_f64().unwrap_or(0.0)
    );
    let s = json!({
        "demos": records.len(),
        "new_demos": new,
        "rejections": tally.rejections,
        "failed_plans": tally.failed_plans,
        "stages": tally.stages.iter().map(|(k, (s, n))| (k.clone(), json!({"seconds": s, "frames": n}))).collect::<BTreeMap<_, _>>(),
        "wall_s": wall_s,
        "bytes": bytes,
    });
    data::atomic::write_json(&f.out.join("summary.json"), &s)?;
    Ok(())
}

#[derive(clap::Args)]
pub struct MergeArgs {
    /// The shards' output folders (`infer run --shard i/n --out PART`), every shard once.
    #[arg(long, num_args = 1.., required = true)]
    pub parts: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
}

/// Hard-link `from` to `to` (a copy across file systems).
fn link(from: &Path, to: &Path) -> Result<()> {
    data::atomic::ensure_parent(to)?;
    if std::fs::hard_link(from, to).is_err() {
        std::fs::copy(from, to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    }
    Ok(())
}

/// `infer merge`: one dataset from the shards of a run, in global demo order.
pub fn merge(a: MergeArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    anyhow::ensure!(!a.out.exists(), "{} exists: merge into a new folder", a.out.display());
    let body = |p: &Path| -> Result<String> {
        let s = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        Ok(s.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n"))
    };
    let first = a.parts[0].join("config.resolved.toml");
    let want = body(&first)?;
    let mut shards = vec![];
    let mut all: Vec<(DemoRecord, PathBuf)> = vec![];
    let mut total = 0;
    for p in &a.parts {
        let c = p.join("config.resolved.toml");
        anyhow::ensure!(
            body(&c)? == want,
            "{} differs from {}: these are not shards of one run",
            c.display(),
            first.display()
        );
        let s: Shard = data::atomic::read_json(&p.join("shard.json"))?;
        shards.push(s);
        let m: serde_json::Value = data::atomic::read_json(&p.join("manifest.json"))
            .with_context(|| format!("{}: not a finished shard (run it again with --resume)", p.display()))?;
        total = m["total_pairs"].as_u64().unwrap_or(0) as usize;
        for r in read_records(&p.join("demos"))? {
            verify(&p.join("agibot"), &r).with_context(|| format!("shard {}", p.display()))?;
            all.push((r, p.clone()));
        }
    }
    let n = shards[0].count;
    let mut idx: Vec<usize> = shards.iter().map(|s| s.index).collect();
    idx.sort();
    anyhow::ensure!(
        shards.iter().all(|s| s.count == n) && idx == (0..n).collect::<Vec<_>>(),
        "the parts are shards {:?} of {n}: give every shard exactly once",
        shards.iter().map(|s| format!("{}/{}", s.index, s.count)).collect::<Vec<_>>()
    );
    all.sort_by_key(|(r, _)| r.pair.index);
    let part = PathBuf::from(format!("{}.partial", a.out.display()));
    if part.exists() {
        std::fs::remove_dir_all(&part)?;
    }
    for (r, p) in &all {
        for f in &r.files {
            link(&p.join("agibot").join(&f.path), &part.join("agibot").join(&f.path))?;
        }
        let info =
            data::task_info::find_episode(&p.join(format!("agibot/task_info/task_{}.json", r.task)), &r.episode_id)?;
        add_task_info(&part.join("agibot"), &r.task, info)?;
        data::atomic::write_json(&part.join("demos").join(format!("{}.json", r.name)), r)?;
        let pv = p.join("previews").join(format!("{}.mp4", r.name));
        if pv.exists() {
            link(&pv, &part.join("previews").join(format!("{}.mp4", r.name)))?;
        }
    }
    std::fs::copy(&first, part.join("config.resolved.toml"))?;
    data::atomic::write_json(&part.join("shard.json"), &Shard::ALL)?;
    let (cfg, _) = RunConfig::load(&part.join("config.resolved.toml"), &[])?;
    let mut tally = Tally::default();
    for (r, _) in &all {
        for (k, s) in &r.seconds {
            tally.stages.entry(format!("{k} (in the shards)")).or_default().0 += s;
        }
    }
    let f = Finish { cfg: &cfg, out: &part, shard: Shard::ALL, total_pairs: total };
    finish(&f, &mut tally, t0.elapsed().as_secs_f64())?;
    std::fs::rename(&part, &a.out).with_context(|| format!("moving the merged run to {}", a.out.display()))?;
    println!("merged {} demos of {n} shards into {}", all.len(), a.out.display());
    Ok(())
}
