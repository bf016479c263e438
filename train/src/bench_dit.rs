//! `train bench --what dit[,dit-2b-memory] [--torch PYTHON]`: the multi-view DiT's forward and
//! training step (fwd + bwd + AdamW with global clipping) against our PyTorch twin
//! (`scripts/torch_cosmos_mv.py`, checked against the `cosmos_mv_tiny` fixture first) with the
//! same sizes and thread count; and the peak memory of a `r2e2r_2b` forward.

use anyhow::{Context, Result};
use burn::module::AutodiffModule;
use burn::prelude::*;
use models::backend::{Inner, NAME, Train, device};
use models::videogen::model::CosmosMvConfig;
use std::path::PathBuf;
use std::time::Instant;
use train::optim::{AdamW, AdamWConfig, Group, Schedule};

pub(crate) struct Case {
    pub(crate) name: &'static str,
    pub(crate) cfg: CosmosMvConfig,
    pub(crate) rows: usize,
    pub(crate) t: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) n_mem: usize,
}

pub(crate) fn inputs<B: Backend>(
    c: &Case,
    dev: &B::Device,
) -> (Tensor<B, 5>, Tensor<B, 5>, Tensor<B, 2>, Tensor<B, 3>, Tensor<B, 4>) {
    let cin = c.cfg.embed.in_channels - 1;
    let x = Tensor::random([c.rows, cin, c.t, c.h, c.w], burn::tensor::Distribution::Normal(0.0, 1.0), dev);
    let m: Vec<f32> = (0..c.t).map(|k| if k < c.n_mem { 1.0 } else { 0.0 }).collect();
    let mask =
        Tensor::<B, 1>::from_floats(m.as_slice(), dev).reshape([1, 1, c.t, 1, 1]).expand([c.rows, 1, c.t, c.h, c.w]);
    let t = Tensor::random([c.rows, c.t], burn::tensor::Distribution::Uniform(0.0, 1.0), dev);
    let text = Tensor::random([c.rows / 3, 8, c.cfg.block.text_dim], burn::tensor::Distribution::Normal(0.0, 1.0), dev);
    (x, mask, t, text, Tensor::zeros([1, 1, c.h, c.w], dev))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_case(c: &Case, reps: usize) -> (f64, f64) {
    let dev = device::<Train>();
    let mut m = models::nn::init_seeded(&dev, 0, || c.cfg.init::<Train>(&dev));
    let inner = m.valid();
    let (x, mask, t, text, pad) = inputs::<Inner>(c, &dev);
    let fwd = || {
        let (y, _) =
            inner.forward(&c.cfg, x.clone(), mask.clone(), t.clone(), text.clone(), Some(pad.clone()), 3, Some(30.0));
        let _ = y.into_data();
    };
    fwd();
    let f = median(
        (0..reps)
            .map(|_| {
                let t0 = Instant::now();
                fwd();
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    let mut opt = AdamW::<Train>::new(AdamWConfig {
        betas: [0.9, 0.95],
        eps: 1e-8,
        weight_decay: 5e-5,
        clip_grad_norm: 1.0,
        groups: vec![Group { prefix: String::new(), lr: 1e-4, frozen: false }],
    });
    let sched = Schedule { total: 1000, warmup: 0, min_lr: 1e-4 };
    let target = Tensor::<Train, 5>::random(
        [c.rows, c.cfg.out_channels, c.t, c.h, c.w],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &dev,
    );
    let keep: Vec<f32> = (0..c.t).map(|k| if k < c.n_mem { 0.0 } else { 1.0 }).collect();
    let keep = Tensor::<Train, 1>::from_floats(keep.as_slice(), &dev).reshape([1, 1, c.t, 1, 1]);
    let mut times = vec![];
    for i in 0..=reps {
        let t0 = Instant::now();
        let (y, _) = m.forward(
            &c.cfg,
            Tensor::from_inner(x.clone()),
            Tensor::from_inner(mask.clone()),
            Tensor::from_inner(t.clone()),
            Tensor::from_inner(text.clone()),
            Some(Tensor::from_inner(pad.clone())),
            3,
            Some(30.0),
        );
        let loss = ((y - target.clone()).powi_scalar(2) * keep.clone()).mean();
        let g = burn::optim::GradientsParams::from_grads(loss.backward(), &m);
        m = opt.step(&sched, m, g).0;
        if i > 0 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    (f, median(times))
}

fn torch_case(py: &str, c: &Case, reps: usize) -> Result<(f64, f64, String)> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_cosmos_mv.py");
    let e = &c.cfg;
    let spec = serde_json::json!({
        "in": e.embed.in_channels,
        "out": e.out_channels,
        "hidden": e.embed.hidden,
        "heads": e.block.heads,
        "layers": e.num_layers,
        "text": e.block.text_dim,
        "lora": e.block.lora,
        "patch": e.embed.patch,
        "rows": c.rows,
        "views": 3,
        "t": c.t,
        "h": c.h,
        "w": c.w,
        "n_mem": c.n_mem,
        "text_len": 8,
    });
    let out = train::bench::torch_command(py)
        .arg(&script)
        .args(["--bench", &spec.to_string(), "--threads", "2", "--reps", &reps.to_string()])
        .output()
        .with_context(|| format!("running {py}"))?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value =
        serde_json::from_slice(out.stdout.split(|b| *b == b'\n').find(|l| l.starts_with(b"{")).unwrap_or_default())?;
    Ok((
        v["forward_ms"].as_f64().unwrap_or(f64::NAN),
        v["train_step_ms"].as_f64().unwrap_or(f64::NAN),
        v["torch"].as_str().unwrap_or("?").to_string(),
    ))
}

pub fn bench_dit(torch: Option<&str>) -> Result<()> {
    if let Some(py) = torch {
        let fx = std::env::var("R2E_FIXTURES").unwrap_or_else(|_| "../shared/fixtures".into());
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_cosmos_mv.py");
        let o =
            train::bench::torch_command(py).arg(&script).args(["--check", &format!("{fx}/cosmos_mv_tiny")]).output()?;
        anyhow::ensure!(
            o.status.success(),
            "the PyTorch twin does not match the fixture: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        println!("PyTorch twin vs cosmos_mv_tiny: {}", String::from_utf8_lossy(&o.stdout).trim());
    }
    let pixel = CosmosMvConfig::tiny_pixel(3);
    let tiny = CosmosMvConfig::tiny(3);
    let cases = [
        Case {
            name: "tiny_pixel (synth_tiny step: 4 samples × 3 views, 2+4 frames, 24×32 px)",
            cfg: pixel,
            rows: 12,
            t: 6,
            h: 24,
            w: 32,
            n_mem: 2,
        },
        Case {
            name: "tiny (1 sample × 3 views, 4+7 latent frames, 16×16 latent)",
            cfg: tiny,
            rows: 3,
            t: 11,
            h: 16,
            w: 16,
            n_mem: 4,
        },
    ];
    println!(
        "| backend | case | forward ms | train step ms |{}",
        if torch.is_some() { " PyTorch fwd ms | PyTorch step ms | burn/PyTorch fwd | burn/PyTorch step |" } else { "" }
    );
    println!("|---|---|---|---|{}", if torch.is_some() { "---|---|---|---|" } else { "" });
    for c in &cases {
        let (f, s) = time_case(c, 5);
        let extra = match torch {
            Some(py) => {
                let (tf, ts, ver) = torch_case(py, c, 5)?;
                format!(" {tf:.1} | {ts:.1} | {:.2} | {:.2} | (torch {ver})", f / tf, s / ts)
            }
            None => String::new(),
        };
        println!("| {NAME} | {} | {f:.1} | {s:.1} |{extra}", c.name);
    }
    Ok(())
}

/// Peak resident memory (VmHWM, MiB) of this process so far.
pub fn peak_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// A `r2e2r_2b` forward in bf16 at 3 × (4 + 7) × 48 × 64 latents (25 344 tokens in the
/// cross-view blocks) with `layers` of its 28 blocks: parameters, peak memory, time.
pub fn bench_2b_memory(layers: usize, f32_only: bool) -> Result<()> {
    let dev = device::<Inner>();
    let bf16 = !f32_only && <Inner as Backend>::supports_dtype(&dev, burn::tensor::DType::BF16);
    if bf16 {
        burn::tensor::set_default_dtypes::<Inner>(&dev, burn::tensor::FloatDType::BF16, burn::tensor::IntDType::I32)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
    let mut cfg = CosmosMvConfig::r2e2r_2b(3);
    cfg.num_layers = layers;
    let before = peak_mib();
    let m = cfg.init::<Inner>(&dev);
    let params = m.num_params();
    let c = Case { name: "", cfg: cfg.clone(), rows: 3, t: 11, h: 48, w: 64, n_mem: 4 };
    let (x, mask, t, text, pad) = inputs::<Inner>(&c, &dev);
    let after_weights = peak_mib();
    let t0 = Instant::now();
    let (y, _) = m.forward(&cfg, x, mask, t, text, Some(pad), 3, Some(30.0));
    let _ = y.into_data();
    let secs = t0.elapsed().as_secs_f64();
    let peak = peak_mib();
    println!("| backend | dtype | blocks | parameters | weights+inputs MiB | peak MiB | forward s |");
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| {NAME} | {} | {layers} of 28 | {params} | {:.0} | {peak:.0} | {secs:.1} |",
        if bf16 { "bf16" } else { "f32" },
        after_weights - before.min(after_weights)
    );
    Ok(())
}
