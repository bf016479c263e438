//! The video condition study (docs/videogen.md): the shipped recipe
//! (`configs/videogen/synth_64.toml`) trained with all conditions and with each one ablated
//! (same data, steps and seeds; the ablated condition is zero in training and in generation),
//! for each training seed; then every held-out episode (seed 977, never trained on) generated
//! whole with true and with noisy depth; mean PSNR / SSIM with 95 % t-intervals over
//! (seed, episode).

use super::{ReproduceArgs, Runner, Step, Tools, write_doc};
use anyhow::{Context, Result};
use std::path::Path;

/// (run, `--set`s of `train videogen`).
pub const RUNS: &[(&str, &[&str])] = &[
    ("full", &[]),
    ("no_depth", &["conditions.depth=false"]),
    ("no_canny", &["conditions.canny=false"]),
    ("no_action", &["conditions.traj=false"]),
    ("no_rays", &["conditions.rays=false"]),
    ("no_dropout", &["conditions.depth_dropout=0", "conditions.canny_dropout=0", "conditions.all_dropout=0"]),
];

fn synth(out: &Path, episodes: usize, frames: usize, seed: u64) -> Vec<String> {
    let a = ["synth", "--width", "96", "--height", "72"].map(String::from);
    let b = [
        "--out".into(),
        out.display().to_string(),
        "--episodes".into(),
        episodes.to_string(),
        "--frames".into(),
        frames.to_string(),
        "--seed".into(),
        seed.to_string(),
    ];
    a.into_iter().chain(b).collect()
}

pub fn run(a: &ReproduceArgs, cache: &Path, tools: &Tools) -> Result<()> {
    let v = &a.video;
    let runs: Vec<&(&str, &[&str])> =
        RUNS.iter().filter(|(n, _)| v.video_runs.is_empty() || v.video_runs.iter().any(|r| r == n)).collect();
    anyhow::ensure!(!runs.is_empty(), "--video-runs names none of {:?}", RUNS.iter().map(|r| r.0).collect::<Vec<_>>());
    let dir = cache.join(format!(
        "video_{}x{}f{}",
        v.video_train_episodes,
        v.video_frames,
        v.video_max_frames.map(|n| format!("_gen{n}")).unwrap_or_default()
    ));
    let mut r = Runner::new(dir.clone(), 2 + 3 * runs.len() * v.video_seeds.len())?;
    let (train, held) = (dir.join("train"), dir.join("heldout"));
    for (name, root, n, seed) in
        [("train_data", &train, v.video_train_episodes, 21), ("heldout_data", &held, v.video_heldout, 977)]
    {
        let (done, fresh) = (root.with_extension("done"), Some(root.to_path_buf()));
        let args = synth(root, n, v.video_frames, seed);
        r.run(Step { name: name.into(), done, touch: true, fresh, program: tools.infer.clone(), args })?;
    }
    let eps = data::agibot::episode_ids(&held, "9001")?;
    let roots = format!("data.roots=[{:?},{:?}]", train.display().to_string(), held.display().to_string());
    for &seed in &v.video_seeds {
        for (run, sets) in &runs {
            let name = format!("{run}_s{seed}");
            let d = dir.join("runs").join(&name);
            let mut args: Vec<String> = vec!["videogen".into(), "--config".into()];
            args.push(a.configs.join("videogen/synth_64.toml").display().to_string());
            for s in [
                roots.clone(),
                format!("data.val_episodes={}", eps.len()),
                format!("run.out_dir={:?}", dir.join("runs").display().to_string()),
                format!("run.name={name:?}"),
                format!("run.seed={seed}"),
                format!("run.steps={}", v.video_steps),
                "run.eval_every=0".into(),
            ]
            .into_iter()
            .chain(sets.iter().map(|s| s.to_string()))
            {
                args.extend(["--set".into(), s]);
            }
            if d.join("checkpoints").exists() {
                args.extend(["--resume".into(), d.display().to_string()]);
            }
            let (done, program) = (d.join("model.bpk"), tools.train.clone());
            r.run(Step { name: format!("train_{name}"), done, touch: false, fresh: None, program, args })?;
            for depth in ["truth", "noisy"] {
                let out = d.join("heldout").join(depth);
                let mut args: Vec<String> = ["videogen", "--run"].map(String::from).into();
                args.push(d.display().to_string());
                args.extend(["--root".into(), held.display().to_string(), "--task".into(), "9001".into()]);
                args.push("--episode".into());
                args.extend(eps.iter().cloned());
                args.extend(["--depth".into(), depth.into(), "--seed".into(), "1".into()]);
                if let Some(n) = v.video_max_frames {
                    args.extend(["--max-frames".into(), n.to_string()]);
                }
                args.extend(["--out".into(), out.display().to_string()]);
                let (done, fresh) = (out.join("done"), Some(out.clone()));
                r.run(Step {
                    fresh,
                    name: format!("generate_{name}_{depth}"),
                    done,
                    touch: true,
                    program: tools.infer.clone(),
                    args,
                })?;
            }
        }
    }
    r.finish();
    table(&dir, &a.docs, &runs, v, &eps)
}

/// Mean and 95 % t-interval half-width (t ≈ 2.0) over the units.
fn ci(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n.max(1.0);
    if v.len() < 2 {
        return (m, f64::NAN);
    }
    let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    (m, 2.0 * sd / n.sqrt())
}

fn table(dir: &Path, docs: &Path, runs: &[&(&str, &[&str])], v: &super::VideoStudyArgs, eps: &[String]) -> Result<()> {
    let seeds = &v.video_seeds;
    let gen_frames = v.video_max_frames.map_or("all".to_string(), |n| format!("the first {n}"));
    let mut md = format!(
        "# The video condition study (`infer reproduce --what video`)\n\nWritten by `infer reproduce --what video` \
         (git {}); protocol in docs/videogen.md. Size: {} training episodes and {} held-out ones of {} frames at \
         96×72, {} training steps per run, {gen_frames} frames of each held-out episode generated and scored. \
         Training seeds {seeds:?}, held-out episodes {}; mean ± 95 % t-interval over (seed, episode).\n\n\
         | run | PSNR dB (true depth) | SSIM | PSNR dB (noisy depth) | SSIM |\n|---|---|---|---|---|\n",
        data::config::git_revision(),
        v.video_train_episodes,
        v.video_heldout,
        v.video_frames,
        v.video_steps,
        eps.join(", ")
    );
    let mut csv = String::from("run,depth,seed,episode,psnr,ssim\n");
    let fmt = |(m, h): (f64, f64)| if h.is_finite() { format!("{m:.2} ± {h:.2}") } else { format!("{m:.2}") };
    let mut bars = vec![];
    for (run, _) in runs {
        let mut row = format!("| {run} |");
        let mut psnr_truth = 0.0;
        for depth in ["truth", "noisy"] {
            let (mut p, mut s) = (vec![], vec![]);
            for seed in seeds {
                for ep in eps {
                    let path = dir.join(format!("runs/{run}_s{seed}/heldout/{depth}/9001_{ep}/metrics.json"));
                    let m: serde_json::Value = data::atomic::read_json(&path)?;
                    let get = |k: &str| m[k].as_f64().with_context(|| format!("{}: no `{k}`", path.display()));
                    let (psnr, ssim) = (get("psnr")?, get("ssim")?);
                    csv += &format!("{run},{depth},{seed},{ep},{psnr:.4},{ssim:.4}\n");
                    p.push(psnr);
                    s.push(ssim);
                }
            }
            if depth == "truth" {
                psnr_truth = ci(&p).0;
            }
            row += &format!(" {} | {} |", fmt(ci(&p)), fmt(ci(&s)));
        }
        md += &format!("{row}\n");
        bars.push((run.to_string(), psnr_truth));
    }
    md += "\n![held-out PSNR with true depth](video.png)\n";
    write_doc(&docs.join("video.md"), md.as_bytes())?;
    write_doc(&docs.join("video.csv"), csv.as_bytes())?;
    super::chart::write_png(&docs.join("video.png"), &super::chart::value_bars("HELD-OUT PSNR DB, TRUE DEPTH", &bars))?;
    println!("{md}");
    Ok(())
}
