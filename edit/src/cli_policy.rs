//! `infer policy-eval`: a trained policy (`train policy`) in closed loop in the synthetic world
//! (`data::synth::sim`) on fixed evaluation layouts: success rate with its 95 % Wilson interval,
//! per-layout results, and a video of the first layouts for looking.

use anyhow::{Context, Result};
use data::synth::sim::{Action, Sim, SimConfig};
use data::video::{RgbFrame, VideoCodec, VideoWriter};
use indicatif::{ProgressBar, ProgressStyle};
use models::backend::{Inner, device};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct PolicyEvalArgs {
    /// A `train policy` run folder (`policy.json`, `norm.json`, `model.bpk`).
    #[arg(long)]
    pub run: PathBuf,
    /// Evaluation layouts (seeds `seed`, `seed + 1`, …; keep them apart from training seeds).
    #[arg(long, default_value_t = 50)]
    pub layouts: usize,
    #[arg(long, default_value_t = 100_000)]
    pub seed: u64,
    /// Evaluate in one fixed workspace (the `--scene-seed` of the demos): only the layouts vary.
    /// Without it every layout draws a whole scene.
    #[arg(long)]
    pub scene_seed: Option<u64>,
    /// Time limit per episode, steps at 30 fps.
    #[arg(long, default_value_t = 240)]
    pub max_steps: usize,
    /// Actions of each predicted chunk executed before predicting again.
    #[arg(long, default_value_t = 5)]
    pub execute: usize,
    #[arg(long)]
    pub out: PathBuf,
    /// Layouts recorded as video (`episode_<k>.mp4`, three views side by side).
    #[arg(long, default_value_t = 2)]
    pub videos: usize,
}

/// Wilson score interval of `k` successes in `n` trials at 95 %.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, nf, p) = (1.96f64, n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / nf;
    let c = (p + z * z / (2.0 * nf)) / d;
    let h = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

pub fn run(a: PolicyEvalArgs) -> Result<()> {
    use burn::prelude::*;
    let dev = device::<Inner>();
    let (cfg, norm, policy) = models::policy::load_run::<Inner>(&a.run, &dev)
        .with_context(|| format!("loading the policy from {}", a.run.display()))?;
    anyhow::ensure!(
        a.execute >= 1 && a.execute <= cfg.horizon,
        "--execute must be 1 … {} (the policy's horizon)",
        cfg.horizon
    );
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let sc = SimConfig { width: cfg.width as u32, height: cfg.height as u32, ..Default::default() };
    let bar = ProgressBar::new(a.layouts as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} eval [{bar:30}] {pos}/{len} layouts  {msg}  [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut results = vec![];
    for k in 0..a.layouts {
        let seed = a.seed + k as u64;
        let mut sim = match a.scene_seed {
            Some(s) => Sim::in_workspace(s, seed, sc.clone()),
            None => Sim::random(seed, sc.clone()),
        };
        let mut video = if k < a.videos {
            let p = a.out.join(format!("episode_{k:03}.mp4"));
            Some(VideoWriter::create(&p, VideoCodec::H264, 3 * 2 * sc.width, 2 * sc.height, 30)?)
        } else {
            None
        };
        let (mut success, mut steps, mut grasped) = (false, 0, false);
        'episode: while steps < a.max_steps {
            let views = sim.render();
            let im: Vec<f32> = views
                .iter()
                .flat_map(|f| (0..3).flat_map(move |c| f.data.chunks_exact(3).map(move |p| p[c] as f32 / 255.0)))
                .collect();
            let x =
                Tensor::<Inner, 1>::from_floats(im.as_slice(), &dev).reshape([1, cfg.views, 3, cfg.height, cfg.width]);
            let s =
                Tensor::<Inner, 1>::from_floats(norm.state(&sim.state()).as_slice(), &dev).reshape([1, cfg.state_dim]);
            let chunk: Vec<f32> = policy.forward(&cfg, x, s).into_data().to_vec().context("policy output as f32")?;
            for h in 0..a.execute {
                let act = norm.unaction(&chunk[h * cfg.action_dim..(h + 1) * cfg.action_dim]);
                let joints: [f64; 14] = std::array::from_fn(|j| act[j] as f64);
                let info = sim.step(&Action { joints, gripper: [act[14] as f64, act[15] as f64] });
                steps += 1;
                grasped |= info.grasped.is_some();
                if let Some(v) = video.as_mut() {
                    let f = sim.render();
                    let tiles: Vec<RgbFrame> = f.to_vec();
                    v.push(&edit::dataset::preview::grid(&tiles, 3).upscaled(2))?;
                }
                if info.success {
                    success = true;
                    break 'episode;
                }
            }
        }
        if let Some(v) = video {
            v.finish()?;
        }
        results.push(
            serde_json::json!({"layout": k, "seed": seed, "success": success, "grasped": grasped, "steps": steps}),
        );
        let n_ok = results.iter().filter(|r| r["success"] == true).count();
        bar.set_message(format!("{n_ok}/{} succeeded", k + 1));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let n_ok = results.iter().filter(|r| r["success"] == true).count();
    let (lo, hi) = wilson(n_ok, a.layouts);
    let summary = serde_json::json!({
        "run": a.run.display().to_string(),
        "layouts": a.layouts,
        "successes": n_ok,
        "grasps": results.iter().filter(|r| r["grasped"] == true).count(),
        "success_rate": n_ok as f64 / a.layouts.max(1) as f64,
        "wilson95": [lo, hi],
        "seed": a.seed,
        "scene_seed": a.scene_seed,
        "max_steps": a.max_steps,
        "execute": a.execute,
        "results": results,
    });
    data::atomic::write_json(&a.out.join("eval.json"), &summary)?;
    println!(
        "{}: {n_ok}/{} layouts succeeded ({:.0} %, 95 % interval {:.0}–{:.0} %)",
        a.run.display(),
        a.layouts,
        100.0 * n_ok as f64 / a.layouts.max(1) as f64,
        100.0 * lo,
        100.0 * hi
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn wilson_matches_the_textbook_values() {
        // 10/20: 0.299–0.701; 0/20: 0–0.161.
        let (lo, hi) = super::wilson(10, 20);
        assert!((lo - 0.2993).abs() < 1e-3 && (hi - 0.7007).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = super::wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
    }
}
