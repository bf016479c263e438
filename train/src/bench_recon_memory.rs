//! `train bench --what recon-memory:PRESET[:DEPTH]`: peak memory and time of one `train recon`
//! step (hybrid loss, AdamW, one 3-view 294×518 sample) with and without gradient
//! checkpointing, each row in a process of its own so that one row's freed memory does not
//! hide the next one's peak. `DEPTH` keeps that many DINO blocks and frame/global pairs (the
//! DPT heads read the last layers that remain), to extrapolate `vggt_1b` from a few blocks.

use anyhow::{Context, Result};
use data::config::load;
use std::path::PathBuf;
use train::bench;

const VIEWS: usize = 3;
const H: usize = 294;
const W: usize = 518;

/// The table: one child process per (depth, checkpointing) row.
pub(crate) fn table(spec: &str) -> Result<()> {
    let mut parts = spec.trim_start_matches(':').split(':');
    let preset = parts.next().filter(|p| !p.is_empty()).unwrap_or("mid").to_string();
    let depths: Vec<Option<usize>> = match parts.next() {
        Some(d) => {
            d.split('+').map(|d| d.parse().map(Some).context("recon-memory:PRESET:D1+D2")).collect::<Result<_>>()?
        }
        None => vec![None],
    };
    println!(
        "| backend | preset | blocks (DINO, frame+global pairs) | checkpointing | {VIEWS} × {H}×{W} step ms | peak MiB |"
    );
    println!("|---|---|---|---|---|---|");
    let exe = std::env::current_exe().context("the benchmark's own binary")?;
    for d in &depths {
        for ckpt in [false, true] {
            let row = format!("recon-memory-row:{preset}:{}:{}", d.unwrap_or(0), ckpt as u8);
            let out = std::process::Command::new(&exe).args(["bench", "--what", &row]).output()?;
            let text = String::from_utf8_lossy(&out.stdout);
            anyhow::ensure!(out.status.success(), "{row}: {}", String::from_utf8_lossy(&out.stderr));
            for l in text.lines().filter(|l| l.starts_with("| ")) {
                println!("{l}");
            }
        }
    }
    println!();
    Ok(())
}

/// One row, in this process: build, one step, print.
pub(crate) fn row(spec: &str) -> Result<()> {
    use models::backend::{NAME, Train, device};
    let f: Vec<&str> = spec.trim_start_matches(':').split(':').collect();
    let (preset, depth, ckpt) = match f.as_slice() {
        [p, d, c] => (p.to_string(), d.parse::<usize>()?, *c == "1"),
        _ => anyhow::bail!("recon-memory-row:PRESET:DEPTH:0|1, not {spec}"),
    };
    let dev = device::<Train>();
    let mut cfg: train::recon::config::ReconConfig = load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml"),
        &["optim.bf16=false".into()],
    )?
    .parse()?;
    cfg.model.gradient_checkpointing = ckpt;
    let mut mc = models::vggt::VggtConfig::preset(&preset).context("preset: tiny, mid or vggt_1b")?;
    if depth > 0 {
        mc.aggregator.depth = depth;
        mc.aggregator.dino.depth = depth;
        mc.aggregator.aa_block_size = 1;
        for h in [&mut mc.depth_head, &mut mc.point_head].into_iter().flatten() {
            h.intermediate_layer_idx = h.intermediate_layer_idx.map(|i| i.min(depth - 1));
        }
    }
    let (dino, pairs) = (mc.aggregator.dino.depth, mc.aggregator.depth);
    let model = models::nn::init_seeded(&dev, 0, || mc.init::<Train>(&dev));
    let mut opt = train::recon::trainer::optimizer::<Train>(&cfg);
    let sched = train::optim::Schedule { total: 100, warmup: 0, min_lr: 0.0 };
    let batch = bench::random_recon_batch(1, VIEWS, H, W);
    let t = std::time::Instant::now();
    let (g, _) = train::recon::trainer::micro_step(&model, &batch, &cfg, &dev)?;
    let _ = opt.step(&sched, model, g);
    let ms = 1e3 * t.elapsed().as_secs_f64();
    let on = if ckpt { "every block" } else { "off" };
    println!("| {NAME} | {preset} | {dino}, {pairs} | {on} | {ms:.0} | {:.0} |", bench::peak_rss_mib());
    Ok(())
}
