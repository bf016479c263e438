//! The geometry ablation (docs/recon.md): the tiny Metric-VGGT preset trained on real-flavour
//! and sim-flavour synthetic episodes with the hybrid recipe, sim only and real only (only
//! `data.real_ratio` differs), evaluated on a held-out real-flavour episode against its true
//! depth and poses and on a held-out sim episode; plus the point-cloud picture.

use super::{ReproduceArgs, Runner, Step, Tools, write_doc};
use anyhow::{Context, Result};
use std::path::Path;

/// (run, label, `data.real_ratio`).
const RUNS: &[(&str, &str, &str)] =
    &[("hybrid", "hybrid (real + sim)", "-1"), ("sim_only", "sim only", "0"), ("real_only", "real only", "1")];

/// (folder, flavour, episodes, seed, `--truth` for its frames).
const DATA: &[(&str, &str, usize, u64, bool)] = &[
    ("real_train", "real", 3, 1, false),
    ("sim_train", "sim", 3, 2, false),
    ("real_eval", "real", 1, 100, true),
    ("sim_eval", "sim", 1, 200, false),
];

const METRICS: &[(&str, &str, usize)] = &[
    ("abs_rel", "depth AbsRel", 3),
    ("delta_1_25", "δ<1.25", 3),
    ("rmse_m", "depth RMSE m", 3),
    ("rot_err_deg", "rotation err °", 1),
    ("trans_err_m", "translation err m", 3),
    ("auc30", "AUC@30", 3),
];

pub fn run(a: &ReproduceArgs, cache: &Path, tools: &Tools) -> Result<()> {
    let steps = a.geometry_steps;
    let dir = cache.join(format!("geometry_{}f_{steps}", a.geometry_frames));
    let mut r = Runner::new(dir.clone(), 2 * DATA.len() + RUNS.len() + 1)?;
    for (name, flavor, n, seed, truth) in DATA {
        let (ep, fr) = (dir.join("synth").join(name), dir.join("frames").join(name));
        let done = ep.with_extension("done");
        let mut args: Vec<String> =
            ["synth", "--flavor", flavor, "--width", "320", "--height", "240"].map(String::from).into();
        args.extend(["--out".into(), ep.display().to_string(), "--episodes".into(), n.to_string()]);
        args.extend(["--seed".into(), seed.to_string(), "--frames".into(), a.geometry_frames.to_string()]);
        let fresh = Some(ep.clone());
        r.run(Step { name: format!("synth_{name}"), done, touch: true, fresh, program: tools.infer.clone(), args })?;
        let done = fr.with_extension("done");
        let mut args: Vec<String> = ["frames", "--flavor", flavor].map(String::from).into();
        args.extend(["--from".into(), ep.display().to_string(), "--out".into(), fr.display().to_string()]);
        if *truth {
            args.push("--truth".into());
        }
        let fresh = Some(fr.clone());
        r.run(Step { name: format!("frames_{name}"), done, touch: true, fresh, program: tools.infer.clone(), args })?;
    }
    let root = |n: &str| format!("[{:?}]", dir.join("frames").join(n).display().to_string());
    let sets: Vec<String> = vec![
        format!("data.real={}", root("real_train")),
        format!("data.sim={}", root("sim_train")),
        format!("data.eval_real={}", root("real_eval")),
        format!("data.eval_sim={}", root("sim_eval")),
        format!("run.steps={steps}"),
        format!("run.eval_every={steps}"),
        "data.aug.base_width=112".into(),
        format!("run.out_dir={:?}", dir.join("runs").display().to_string()),
    ];
    let cfg = a.configs.join("recon/synth_tiny.toml").display().to_string();
    for (name, _, ratio) in RUNS {
        let d = dir.join("runs").join(name);
        let mut args: Vec<String> = vec!["recon".into(), "--config".into(), cfg.clone()];
        for s in sets.iter().cloned().chain([format!("data.real_ratio={ratio}"), format!("run.name={name:?}")]) {
            args.extend(["--set".into(), s]);
        }
        if d.join("checkpoints").exists() {
            args.extend(["--resume".into(), d.display().to_string()]);
        }
        r.run(Step {
            fresh: None,
            name: format!("train_{name}"),
            done: d.join("model.bpk"),
            touch: false,
            program: tools.train.clone(),
            args,
        })?;
    }
    let fig = a.docs.join("geometry.png");
    let mut args: Vec<String> = vec!["recon-figure".into(), "--config".into(), cfg];
    for s in &sets {
        args.extend(["--set".into(), s.clone()]);
    }
    args.push("--runs".into());
    args.extend(RUNS.iter().map(|r| dir.join("runs").join(r.0).display().to_string()));
    args.extend(["--sample".into(), "2".into(), "--out".into(), fig.display().to_string()]);
    std::fs::create_dir_all(&a.docs).with_context(|| format!("creating {}", a.docs.display()))?;
    // The picture is redrawn every time (the runs may have changed since).
    let _ = std::fs::remove_file(&fig);
    r.run(Step { name: "figure".into(), done: fig, touch: false, fresh: None, program: tools.train.clone(), args })?;
    r.finish();
    table(&dir, &a.docs, steps)
}

/// The last evaluation of `set` in a run's `metrics.jsonl`.
fn last_eval(run: &Path, set: &str) -> Result<serde_json::Value> {
    let p = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    text.lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["event"] == "eval" && v["set"] == set)
        .map(|v| v["metrics"].clone())
        .with_context(|| format!("{}: no `{set}` evaluation", p.display()))
}

fn table(dir: &Path, docs: &Path, steps: usize) -> Result<()> {
    let mut md = format!(
        "# The geometry ablation (`infer reproduce --what geometry`)\n\nWritten by `infer reproduce --what geometry` \
         (git {}), {steps} steps per run; protocol in docs/recon.md.\n\n| recipe | held-out set |",
        data::config::git_revision()
    );
    for (_, label, _) in METRICS {
        md += &format!(" {label} |");
    }
    md += &format!("\n|---|---|{}\n", "---|".repeat(METRICS.len()));
    let mut csv = format!("recipe,set,{}\n", METRICS.iter().map(|m| m.0).collect::<Vec<_>>().join(","));
    for set in ["real", "sim"] {
        for (name, label, _) in RUNS {
            let m = last_eval(&dir.join("runs").join(name), set)?;
            let shown = if set == "real" { "real, true geometry" } else { "sim" };
            md += &format!("| {label} | {shown} |");
            let mut vals = vec![];
            for (k, _, digits) in METRICS {
                let v = m[k].as_f64().with_context(|| format!("{name}: no `{k}`"))?;
                md += &format!(" {v:.digits$} |");
                vals.push(format!("{v:.5}"));
            }
            md += "\n";
            csv += &format!("{name},{set},{}\n", vals.join(","));
        }
    }
    md += "\n![point clouds: truth, hybrid, sim only, real only](geometry.png)\n";
    write_doc(&docs.join("geometry.md"), md.as_bytes())?;
    write_doc(&docs.join("geometry.csv"), csv.as_bytes())?;
    println!("{md}");
    Ok(())
}
