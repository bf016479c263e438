//! `train bench --what dit-train-memory[:L1+L2[:HxW]]`: peak memory and time of one `r2e2r_2b`
//! training step (forward, masked MSE on the future frames, backward, AdamW with clipping; f32)
//! with `L` of its 28 blocks, with and without gradient checkpointing, at 3 views × (4 + 7)
//! latent frames × H×W latents (default 24×32: a quarter of the paper's 48×64 tokens, so that a
//! row takes minutes on 2 cores, not hours). Each row runs in a process of its own so that one
//! row's freed memory does not hide the next one's peak.

use anyhow::{Context, Result};
use burn::prelude::*;
use models::nn::staged::{Plain, Staged};
use models::videogen::checkpoint::DitRunner;
use models::videogen::model::CosmosMvConfig;
use train::bench::peak_rss_mib;
use train::optim::{AdamW, AdamWConfig, Group, Schedule};

const VIEWS: usize = 3;
const FRAMES: usize = 11;
const MEMORY: usize = 4;

fn parse_hw(s: Option<&str>) -> Result<(usize, usize)> {
    let Some(s) = s else { return Ok((24, 32)) };
    let (h, w) = s.split_once('x').context("dit-train-memory:L1+L2:HxW")?;
    Ok((h.parse()?, w.parse()?))
}

/// The table: one child process per (blocks, checkpointing) row.
pub(crate) fn table(spec: &str) -> Result<()> {
    let mut parts = spec.trim_start_matches(':').split(':');
    let layers: Vec<usize> = match parts.next().filter(|p| !p.is_empty()) {
        Some(d) => d.split('+').map(|d| d.parse().context("dit-train-memory:L1+L2")).collect::<Result<_>>()?,
        None => vec![1, 2],
    };
    let (h, w) = parse_hw(parts.next())?;
    let tokens = VIEWS * FRAMES * h * w / 4;
    println!(
        "| backend | blocks of 28 | parameters | checkpointing | {VIEWS} × ({MEMORY}+{}) × {h}×{w} latents ({tokens} tokens) step s | forward+backward peak MiB | step peak MiB |",
        FRAMES - MEMORY
    );
    println!("|---|---|---|---|---|---|---|");
    let exe = std::env::current_exe().context("the benchmark's own binary")?;
    for l in &layers {
        for ckpt in [false, true] {
            let row = format!("dit-train-memory-row:{l}:{h}x{w}:{}", ckpt as u8);
            let out = std::process::Command::new(&exe).args(["bench", "--what", &row]).output()?;
            anyhow::ensure!(out.status.success(), "{row}: {}", String::from_utf8_lossy(&out.stderr));
            for l in String::from_utf8_lossy(&out.stdout).lines().filter(|l| l.starts_with("| ")) {
                println!("{l}");
            }
        }
    }
    println!();
    Ok(())
}

/// One row, in this process: build, one training step, print.
pub(crate) fn row(spec: &str) -> Result<()> {
    use models::backend::{NAME, Train, device};
    let f: Vec<&str> = spec.trim_start_matches(':').split(':').collect();
    let (layers, (h, w), ckpt) = match f.as_slice() {
        [l, hw, c] => (l.parse::<usize>()?, parse_hw(Some(hw))?, *c == "1"),
        _ => anyhow::bail!("dit-train-memory-row:L:HxW:0|1, not {spec}"),
    };
    let dev = device::<Train>();
    let mut cfg = CosmosMvConfig::r2e2r_2b(VIEWS);
    cfg.num_layers = layers;
    let c = crate::bench_dit::Case { name: "", cfg: cfg.clone(), rows: VIEWS, t: FRAMES, h, w, n_mem: MEMORY };
    let m = models::nn::init_seeded(&dev, 0, || cfg.init::<Train>(&dev));
    let params = m.num_params();
    let (x, mask, t, text, pad) = crate::bench_dit::inputs::<Train>(&c, &dev);
    let target = Tensor::<Train, 5>::random(
        [VIEWS, cfg.out_channels, FRAMES, h, w],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &dev,
    );
    let keep: Vec<f32> = (0..FRAMES).map(|k| if k < MEMORY { 0.0 } else { 1.0 }).collect();
    let keep = Tensor::<Train, 1>::from_floats(keep.as_slice(), &dev).reshape([1, 1, FRAMES, 1, 1]);
    let mut opt = AdamW::<Train>::new(AdamWConfig {
        betas: [0.9, 0.999],
        eps: 1e-8,
        weight_decay: 0.1,
        clip_grad_norm: 1.0,
        groups: vec![Group { prefix: String::new(), lr: 1e-4, frozen: false }],
    });
    let sched = Schedule { total: 100, warmup: 0, min_lr: 0.0 };
    let t0 = std::time::Instant::now();
    let mut staged = Staged::<Train>::default();
    let blocks: &mut dyn DitRunner<Train> = if ckpt { &mut staged } else { &mut Plain };
    let (y, _) = m.forward_with(&cfg, x, mask, t, text, Some(pad), VIEWS, Some(30.0), blocks);
    let loss = ((y - target).powi_scalar(2) * keep).mean();
    let mut grads = loss.backward();
    staged.backward(&m, &mut grads);
    let g = burn::optim::GradientsParams::from_grads(grads, &m);
    // Forward and backward (activations) and the optimizer step (moments) peak at different
    // times; the step's peak is the larger of the two.
    let backward_peak = peak_rss_mib();
    let _ = opt.step(&sched, m, g);
    let s = t0.elapsed().as_secs_f64();
    let on = if ckpt { "every block" } else { "off" };
    println!("| {NAME} | {layers} | {params} | {on} | {s:.1} | {backward_peak:.0} | {:.0} |", peak_rss_mib());
    Ok(())
}
