//! The editing ablations (docs/edit.md, "Measured against ground truth"): one 480-frame
//! synthetic source at 518×294 (seed 5), three edited demos per row with the same candidates
//! (`generation.seed = 0`, translations ±10 cm), every 10th output frame of all three views
//! scored against the synthetic world's render of the edited state; rows switch one option
//! (the paper's Fig. 7 and 8 among them) or the source depth.

use super::{ReproduceArgs, Runner, Step, Tools, write_doc};
use anyhow::{Context, Result};
use std::path::Path;

/// (row, label, `--set`s, `--depth`).
const ROWS: &[(&str, &str, &[&str], &str)] = &[
    ("full", "full", &[], "truth"),
    ("no_pose_correction", "`options.pose_correction=false` (Fig. 7)", &["options.pose_correction=false"], "truth"),
    (
        "no_smooth_relocation",
        "`options.smooth_relocation=false` (Fig. 8)",
        &["options.smooth_relocation=false"],
        "truth",
    ),
    ("no_background", "`options.background=\"none\"`", &["options.background=\"none\""], "truth"),
    ("released_fill", "`options.fill=\"released\"`", &["options.fill=\"released\""], "truth"),
    ("arm_overwrite", "`options.arm_overwrite=true`", &["options.arm_overwrite=true"], "truth"),
    ("no_gripper_render", "`options.render_gripper=false`", &["options.render_gripper=false"], "truth"),
    (
        "released_all",
        "all four released choices (no background, released fill, overwrite, gripper points)",
        &[
            "options.background=\"none\"",
            "options.fill=\"released\"",
            "options.arm_overwrite=true",
            "options.render_gripper=false",
        ],
        "truth",
    ),
    ("noisy_depth", "full, `--depth noisy` (σ = 2 mm + 0.5 %, 2 % holes)", &[], "noisy"),
];

const COMMON: &[&str] = &[
    "generation.seed=0",
    "generation.trans_range.object=[[-0.1,-0.1,0.0],[0.1,0.1,0.0]]",
    "generation.trans_range.target=[[-0.1,-0.1,0.0],[0.1,0.1,0.0]]",
    "options.previews=false",
];

pub fn run(a: &ReproduceArgs, cache: &Path, tools: &Tools) -> Result<()> {
    // Another source size is another study: its own folder.
    let dir = cache.join(format!("edit_{}f_{}x{}", a.edit_frames, a.edit_size[0], a.edit_size[1]));
    let mut r = Runner::new(dir.clone(), 1 + ROWS.len())?;
    let src = dir.join("source");
    anyhow::ensure!(a.edit_size.len() == 2, "--edit-size takes a width and a height");
    let mut args: Vec<String> = ["synth", "--episodes", "1", "--seed", "5"].map(String::from).into();
    args.extend(["--frames".into(), a.edit_frames.to_string()]);
    args.extend(["--width".into(), a.edit_size[0].to_string(), "--height".into(), a.edit_size[1].to_string()]);
    args.extend(["--out".into(), src.display().to_string()]);
    let (done, fresh) = (src.with_extension("done"), Some(src.clone()));
    r.run(Step { name: "source".into(), done, touch: true, fresh, program: tools.infer.clone(), args })?;
    let cfg = a.configs.join("edit/synth_world.toml");
    for (name, _, sets, depth) in ROWS {
        let out = dir.join("runs").join(name);
        let mut args: Vec<String> = vec!["edit".into(), "--config".into(), cfg.display().to_string()];
        args.extend(["--root".into(), src.display().to_string(), "--task".into(), "9001".into()]);
        args.extend(["--out".into(), out.display().to_string(), "--demos".into(), "3".into()]);
        args.extend(["--eval-every".into(), "10".into(), "--depth".into(), depth.to_string()]);
        for s in COMMON.iter().chain(sets.iter()) {
            args.extend(["--set".into(), s.to_string()]);
        }
        let done = out.join("edit_summary.json");
        r.run(Step { name: name.to_string(), done, touch: false, fresh: None, program: tools.infer.clone(), args })?;
    }
    r.finish();
    table(&dir, &a.docs)
}

/// Pooled over a row's demos: (MAE m, share > 2 cm, ghost share) of a region.
fn region(evals: &[serde_json::Value], name: &str) -> (f64, f64, f64) {
    let (mut px, mut abs, mut bad, mut ghost) = (0.0, 0.0, 0.0, 0.0);
    for e in evals {
        let r = &e[name];
        let n = r["pixels"].as_f64().unwrap_or(0.0);
        px += n;
        abs += n * r["mae_m"].as_f64().unwrap_or(0.0);
        bad += n * r["bad_2cm"].as_f64().unwrap_or(0.0);
        ghost += n * r["ghost_2cm"].as_f64().unwrap_or(0.0);
    }
    let d = px.max(1.0);
    (abs / d, bad / d, ghost / d)
}

fn table(dir: &Path, docs: &Path) -> Result<()> {
    let mut md = format!(
        "# The editing ablations (`infer reproduce --what edit`)\n\nWritten by `infer reproduce --what edit` (git {}); \
         protocol in docs/edit.md. Errors pooled over each row's three demos' scored pixels; first-frame head change \
         and EE error: mean and max over the demos.\n\n| run | arm MAE / > 2 cm | objects | uncovered MAE / > 2 cm / \
         ghosts | rest | first-frame head change | EE error (max) |\n|---|---|---|---|---|---|---|\n",
        data::config::git_revision()
    );
    let mut csv = String::from(
        "row,arm_mae_mm,arm_bad,objects_mae_mm,objects_bad,uncovered_mae_mm,uncovered_bad,uncovered_ghost,rest_mae_mm,rest_bad,first_frame_change_mm,ee_max_mm\n",
    );
    let mut bars = vec![];
    for (name, label, _, _) in ROWS {
        let run = dir.join("runs").join(name);
        let s: serde_json::Value = data::atomic::read_json(&run.join("edit_summary.json"))?;
        let demos = s["demos"].as_array().with_context(|| format!("{}: no demos", run.display()))?;
        anyhow::ensure!(!demos.is_empty(), "{}: no demo was made", run.display());
        let evals: Vec<serde_json::Value> = demos.iter().map(|d| d["eval"].clone()).collect();
        let mut jump = 0.0;
        let mut ee: f64 = 0.0;
        for d in demos {
            let p = Path::new(d["path"].as_str().unwrap_or_default()).join("meta_info.json");
            let m: serde_json::Value = data::atomic::read_json(&p)?;
            jump += m["first_frame_head_change_m"].as_f64().unwrap_or(f64::NAN) / demos.len() as f64;
            ee = ee.max(m["plan"]["ee_pos_mm_max"].as_f64().unwrap_or(f64::NAN));
        }
        let r: Vec<(f64, f64, f64)> =
            ["arm", "objects", "uncovered", "rest"].iter().map(|n| region(&evals, n)).collect();
        let mm = |x: f64| format!("{:.1} mm", 1e3 * x);
        let pc = |x: f64| format!("{:.1} %", 100.0 * x);
        md += &format!(
            "| {label} | {} / {} | {} / {} | {} / {} / {} | {} / {} | {} | {ee:.2} mm |\n",
            mm(r[0].0),
            pc(r[0].1),
            mm(r[1].0),
            pc(r[1].1),
            mm(r[2].0),
            pc(r[2].1),
            pc(r[2].2),
            mm(r[3].0),
            pc(r[3].1),
            mm(jump)
        );
        csv += &format!(
            "{name},{:.2},{:.4},{:.2},{:.4},{:.2},{:.4},{:.4},{:.2},{:.4},{:.2},{ee:.3}\n",
            1e3 * r[0].0,
            r[0].1,
            1e3 * r[1].0,
            r[1].1,
            1e3 * r[2].0,
            r[2].1,
            r[2].2,
            1e3 * r[3].0,
            r[3].1,
            1e3 * jump
        );
        bars.push((name.to_string(), [r[0].0, r[1].0, r[2].0, r[3].0]));
    }
    md += "\n![depth MAE per region, log scale](edit.png)\n";
    write_doc(&docs.join("edit.md"), md.as_bytes())?;
    write_doc(&docs.join("edit.csv"), csv.as_bytes())?;
    super::chart::write_png(&docs.join("edit.png"), &super::chart::region_bars(&bars))?;
    println!("{md}");
    Ok(())
}
