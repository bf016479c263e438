//! The policy table (issue 16, docs/policy.md): one policy recipe (`configs/policy/synth.toml`)
//! trained on each row's demonstrations and evaluated in closed loop on the same fixed layouts
//! of one workspace.
//!
//! Rows: `scripted_<N>` — the first N scripted demos (our "real" ones: `infer synth`, seed 21,
//! scene seed 7, 120 frames at 96×72, converted to 64×48); `model_<k>x<N>` — the first k scripted
//! demos as sources plus N demos `infer run` made from them with the video model;
//! `render_<k>x<N>` — the same with each edited frame rendered by the synthetic world from its
//! true state (editing quality without video quality). Generated rows of one kind and source
//! count share one `infer run`; smaller N are its first N demos (layouts interleaved over the
//! sources), so the generation-count curve is nested. A suffix `_seed<S>` trains the same row's
//! data with training seed S (`run.seed`; 0 without the suffix): training-seed repeats.

use super::{ReproduceArgs, Runner, Step, Tools};
use anyhow::{Context, Result};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

pub const SEED: u64 = 21;
pub const SCENE_SEED: u64 = 5;
pub const EVAL_SEED: u64 = 100_000;
const FRAMES: usize = 120;
const TASK: &str = "9001";
const POLICY_SIZE: [u32; 2] = [64, 48];

/// The table's rows, in order: Table 1's (scripted 10/20/50; 1/2/5 sources + 200), the
/// rendered row, the generation-count curve, and training-seed repeats of the curve.
pub const TABLE: &[&str] = &[
    "scripted_10",
    "scripted_20",
    "scripted_50",
    "model_1x200",
    "model_2x200",
    "model_5x200",
    "render_1x200",
    "render_1x50",
    "render_1x100",
    "render_1x400",
    "render_1x50_seed1",
    "render_1x200_seed1",
    "render_1x400_seed1",
];

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Scripted,
    Model,
    Render,
}

impl Kind {
    fn mode(self) -> &'static str {
        match self {
            Kind::Model => "model",
            _ => "render",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Row {
    pub name: String,
    pub kind: Kind,
    /// Scripted demos in the training set (the sources of a generated row).
    pub scripted: usize,
    pub generated: usize,
    /// The policy's training seed (`run.seed`).
    pub seed: u64,
}

impl Row {
    pub fn parse(s: &str) -> Result<Row> {
        let bad = || {
            anyhow::anyhow!("row `{s}`: expected scripted_<N>, model_<k>x<N> or render_<k>x<N>, optionally _seed<S>")
        };
        let (base, seed) = match s.rsplit_once("_seed") {
            Some((b, k)) => (b, k.parse::<u64>().ok().filter(|&k| k > 0).ok_or_else(bad)?),
            None => (s, 0),
        };
        let (kind, rest) = base.split_once('_').ok_or_else(bad)?;
        let num = |x: &str| x.parse::<usize>().ok().filter(|&n| n > 0).ok_or_else(bad);
        let (kind, scripted, generated) = match kind {
            "scripted" => (Kind::Scripted, num(rest)?, 0),
            "model" | "render" => {
                let (k, n) = rest.split_once('x').ok_or_else(bad)?;
                (if kind == "model" { Kind::Model } else { Kind::Render }, num(k)?, num(n)?)
            }
            _ => return Err(bad()),
        };
        Ok(Row { name: s.to_string(), kind, scripted, generated, seed })
    }

    /// A label short enough for the chart (`label` cut at 48 characters lost the seed).
    pub fn short_label(&self) -> String {
        let data = match self.kind {
            Kind::Scripted => format!("{} scripted", self.scripted),
            Kind::Model => format!("{} + {} generated, video model", self.scripted, self.generated),
            Kind::Render => format!("{} + {} edited, rendered", self.scripted, self.generated),
        };
        if self.seed == 0 { data } else { format!("{data}, seed {}", self.seed) }
    }

    /// The name of the row's data (shared by its training-seed repeats).
    pub fn data_name(&self) -> &str {
        self.name.rsplit_once("_seed").map_or(&self.name, |(b, _)| b)
    }

    pub fn label(&self) -> String {
        let data = match self.kind {
            Kind::Scripted => format!("{} scripted", self.scripted),
            Kind::Model => format!("{} scripted + {} generated (video model)", self.scripted, self.generated),
            Kind::Render => format!("{} scripted + {} edited, rendered from state", self.scripted, self.generated),
        };
        if self.seed == 0 { data } else { format!("{data}; training seed {}", self.seed) }
    }
}

/// The `infer run` of generated rows of one kind and source count: enough demos per source for
/// the largest row.
fn gen_run(rows: &[Row], kind: Kind, k: usize) -> (String, usize) {
    let n = rows.iter().filter(|r| r.kind == kind && r.scripted == k).map(|r| r.generated).max().unwrap_or(0);
    let per = n.div_ceil(k);
    (format!("{}_{k}x{per}", kind.mode()), per)
}

/// `Runner` with the policy study's shorthands.
struct Ctx(Runner);

impl Ctx {
    fn step(&mut self, name: &str, done: PathBuf, program: &Path, args: Vec<String>) -> Result<()> {
        self.0.run(Step { name: name.into(), done, touch: false, fresh: None, program: program.into(), args })
    }

    fn p(&self, rel: &str) -> PathBuf {
        self.0.dir.join(rel)
    }
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

pub fn run(a: &ReproduceArgs, cache: &Path, tools: &Tools) -> Result<()> {
    let names: Vec<String> =
        if a.rows.is_empty() { TABLE.iter().map(|s| s.to_string()).collect() } else { a.rows.clone() };
    let rows: Vec<Row> = names.iter().map(|n| Row::parse(n)).collect::<Result<_>>()?;
    let groups: BTreeSet<(Kind, usize)> =
        rows.iter().filter(|r| r.kind != Kind::Scripted).map(|r| (r.kind, r.scripted)).collect();
    let counts: BTreeSet<usize> = rows.iter().map(|r| r.scripted).collect();
    let n_steps = 1 + counts.len() + groups.len() + 3 * rows.len() - rows.iter().filter(|r| r.generated == 0).count();
    let mut c = Ctx(Runner::new(cache.join("policy"), n_steps)?);
    // 1. The scripted demos (all rows' scripted sets are their first N).
    let n_max = *counts.iter().max().context("no rows")?;
    let synth = c.p(&format!("scripted/synth_{n_max}"));
    let args: Vec<String> = [
        "synth".to_string(),
        "--out".into(),
        s(&synth),
        "--episodes".into(),
        n_max.to_string(),
        "--frames".into(),
        FRAMES.to_string(),
        "--width".into(),
        "96".into(),
        "--height".into(),
        "72".into(),
        "--seed".into(),
        SEED.to_string(),
        "--scene-seed".into(),
        SCENE_SEED.to_string(),
    ]
    .into();
    // An interrupted `infer synth` is written again from the start (it takes a minute).
    let done = synth.with_extension("done");
    let fresh = Some(synth.clone());
    c.0.run(Step { name: "scripted_synth".into(), done, touch: true, fresh, program: tools.infer.clone(), args })?;
    let ids = data::agibot::episode_ids(&synth, TASK)?;
    for &n in &counts {
        let out = c.p(&format!("lerobot/scripted_{n}"));
        let eps = ids.iter().take(n).cloned().collect::<Vec<_>>().join(",");
        c.step(
            &format!("lerobot_scripted_{n}"),
            out.join("meta/info.json"),
            &tools.infer,
            to_lerobot(&synth, &eps, &out),
        )?;
    }
    // 2. The generated demos, one `infer run` per kind and source count.
    for &(kind, k) in &groups {
        let (name, per) = gen_run(&rows, kind, k);
        let out = c.p(&format!("gen/{name}"));
        let cfg = a.configs.join("infer/policy_synth.toml");
        let mut args = vec![
            "run".to_string(),
            "--config".into(),
            s(&cfg),
            "--out".into(),
            s(&out),
            "--set".into(),
            format!("source.synth.episodes={k}"),
            "--set".into(),
            format!("edit.demos_per_source={per}"),
            "--set".into(),
            format!("videogen.mode=\"{}\"", kind.mode()),
        ];
        if out.exists() {
            args.push("--resume".into());
        }
        c.step(&format!("generate_{name}"), out.join("summary.json"), &tools.infer, args)?;
    }
    // 3. Per row: its generated subset, the policy, its evaluation.
    let steps = a.steps.map(|n| vec!["--set".to_string(), format!("run.steps={n}")]).unwrap_or_default();
    for r in &rows {
        let mut sets = vec![s(&c.p(&format!("lerobot/scripted_{}", r.scripted)))];
        if r.kind != Kind::Scripted {
            let (name, _) = gen_run(&rows, r.kind, r.scripted);
            let run = c.p(&format!("gen/{name}"));
            let eps = first_generated(&run, r.generated)?.join(",");
            let out = c.p(&format!("lerobot/{}", r.data_name()));
            c.step(
                &format!("lerobot_{}", r.data_name()),
                out.join("meta/info.json"),
                &tools.infer,
                to_lerobot(&run.join("agibot"), &eps, &out),
            )?;
            sets.push(s(&out));
        }
        let run_dir = c.p(&format!("runs/{}", r.name));
        let list = sets.iter().map(|d| format!("{d:?}")).collect::<Vec<_>>().join(",");
        let mut args = vec![
            "policy".to_string(),
            "--config".into(),
            s(&a.configs.join("policy/synth.toml")),
            "--set".into(),
            format!("data.datasets=[{list}]"),
            "--set".into(),
            format!("run.out_dir={:?}", s(&c.p("runs"))),
            "--set".into(),
            format!("run.name={:?}", r.name),
        ];
        if r.seed != 0 {
            args.extend(["--set".into(), format!("run.seed={}", r.seed)]);
        }
        args.extend(steps.iter().cloned());
        if run_dir.join("checkpoints").exists() {
            args.extend(["--resume".into(), s(&run_dir)]);
        }
        c.step(&format!("train_{}", r.name), run_dir.join("model.bpk"), &tools.train, args)?;
        let ev = c.p(&format!("eval/{}", r.name));
        let args = vec![
            "policy-eval".to_string(),
            "--run".into(),
            s(&run_dir),
            "--layouts".into(),
            a.layouts.to_string(),
            "--seed".into(),
            EVAL_SEED.to_string(),
            "--scene-seed".into(),
            SCENE_SEED.to_string(),
            "--max-steps".into(),
            a.max_steps.to_string(),
            "--out".into(),
            s(&ev),
            "--videos".into(),
            "1".into(),
        ];
        c.step(&format!("eval_{}", r.name), ev.join("eval.json"), &tools.infer, args)?;
    }
    c.0.finish();
    super::chart::write_policy_table(&rows, &c.0.dir, &a.docs, &c.0.seconds, a.merge)
}

fn to_lerobot(root: &Path, episodes: &str, out: &Path) -> Vec<String> {
    let [w, h] = POLICY_SIZE;
    let a = ["to-lerobot", "--root", &s(root), "--task", TASK, "--episodes", episodes, "--out", &s(out), "--size"]
        .map(String::from);
    a.into_iter().chain([w.to_string(), h.to_string()]).collect()
}

/// The first `n` generated episodes of an `infer run` folder: layouts interleaved over the
/// sources (layout 0 of every source, then layout 1, …).
fn first_generated(run: &Path, n: usize) -> Result<Vec<String>> {
    let mut recs = edit::dataset::manifest::read_records(&run.join("demos"))?;
    recs.sort_by_key(|r| (r.pair.layout, r.pair.source));
    anyhow::ensure!(recs.len() >= n, "{}: {} generated demos, the row needs {n}", run.display(), recs.len());
    Ok(recs.into_iter().take(n).map(|r| r.episode_id).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_and_share_their_generation_runs() {
        let rows: Vec<Row> = TABLE.iter().map(|n| Row::parse(n).unwrap()).collect();
        assert_eq!(
            rows[4],
            Row { name: "model_2x200".into(), kind: Kind::Model, scripted: 2, generated: 200, seed: 0 }
        );
        let r = Row::parse("render_1x50_seed3").unwrap();
        assert_eq!((r.kind, r.scripted, r.generated, r.seed, r.data_name()), (Kind::Render, 1, 50, 3, "render_1x50"));
        assert!(r.label().ends_with("training seed 3"));
        assert_eq!(r.short_label(), "1 + 50 edited, rendered, seed 3");
        assert_eq!(gen_run(&rows, Kind::Render, 1), ("render_1x400".into(), 400));
        assert_eq!(gen_run(&rows, Kind::Model, 5), ("model_5x40".into(), 40));
        for bad in
            ["scripted", "scripted_0", "model_2", "render_ax3", "video_1x2", "scripted_5_seed0", "scripted_5_seedx"]
        {
            assert!(Row::parse(bad).is_err(), "{bad}");
        }
    }
}
