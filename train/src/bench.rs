//! Benchmarks printed as markdown tables (`train bench`): backend matmul and ViT-block speed,
//! AV1 decode throughput, synthetic-world render speed. Medians over repeated runs.

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::backend::AutodiffBackend;
use models::nn::{Block, BlockConfig};
use std::time::Instant;

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Time `f` `reps` times after `warm` warm-up runs; seconds, median.
pub fn time(warm: usize, reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warm {
        f();
    }
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// A command running `python` for the PyTorch side of a table. libgomp's spin settings
/// (`GOMP_SPINCOUNT`, `OMP_WAIT_POLICY`), which a tch run may set for itself (docs/backends.md),
/// are removed: PyTorch runs with the defaults its users get.
pub fn torch_command(python: &str) -> std::process::Command {
    let mut c = std::process::Command::new(python);
    c.env_remove("GOMP_SPINCOUNT").env_remove("OMP_WAIT_POLICY");
    if let Some(lib) = torch_preload() {
        c.env("LD_PRELOAD", lib);
    }
    c
}

/// `R2E_TORCH_PRELOAD`: a library the PyTorch side runs preloaded (e.g. tcmalloc, to compare
/// like with like against a tch build that links it; docs/benchmarks.md).
pub fn torch_preload() -> Option<String> {
    std::env::var("R2E_TORCH_PRELOAD").ok().filter(|v| !v.is_empty())
}

/// GFLOP/s of an n×n×n f32 matmul.
pub fn matmul_gflops<B: Backend>(dev: &B::Device, n: usize) -> f64 {
    let a = Tensor::<B, 2>::random([n, n], Distribution::Normal(0.0, 1.0), dev);
    let b = Tensor::<B, 2>::random([n, n], Distribution::Normal(0.0, 1.0), dev);
    let s = time(3, 10, || {
        let c = a.clone().matmul(b.clone());
        let _ = c.into_data();
    });
    2.0 * (n * n * n) as f64 / s / 1e9
}

/// Forward ms of a pre-norm ViT block (dim 384, 6 heads, MLP 4×) on `tokens` tokens.
pub fn block_fwd_ms<B: Backend>(dev: &B::Device, tokens: usize, fused: bool) -> f64 {
    let blk: Block<B> = BlockConfig::new(384, 6).with_fused_attention(fused).init(dev);
    let x = Tensor::<B, 3>::random([1, tokens, 384], Distribution::Normal(0.0, 1.0), dev);
    1e3 * time(1, 5, || {
        let _ = blk.forward(x.clone()).into_data();
    })
}

/// Forward+backward ms (`loss = y.mean()`).
pub fn block_fwd_bwd_ms<B: AutodiffBackend>(dev: &B::Device, tokens: usize, fused: bool) -> f64 {
    let blk: Block<B> = BlockConfig::new(384, 6).with_fused_attention(fused).init(dev);
    let x = Tensor::<B, 3>::random([1, tokens, 384], Distribution::Normal(0.0, 1.0), dev);
    1e3 * time(1, 5, || {
        let g = blk.forward(x.clone()).mean().backward();
        let _ = blk.mlp.fc1.weight.grad(&g).map(|t| t.into_data());
    })
}

/// Peak resident memory since the last `reset_peak_rss` (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|k| k.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Reset the peak-RSS counter (`echo 5 > /proc/self/clear_refs`).
pub fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// FLOPs of the transformer parts of one VGGT forward (qkv/proj/MLP matmuls and attention;
/// DPT convolutions excluded): 24·N·C² + 4·N²·C per block.
pub fn vggt_transformer_flops(cfg: &models::vggt::VggtConfig, views: usize, h: usize, w: usize) -> f64 {
    let a = &cfg.aggregator;
    let blk = |n: f64, c: f64, r: f64| 2.0 * n * (4.0 * c * c + 2.0 * r * c * c) + 4.0 * n * n * c;
    let hw = ((h / a.dino.patch_size) * (w / a.dino.patch_size)) as f64;
    let s = views as f64;
    let nd = 1.0 + a.dino.num_register_tokens as f64 + hw;
    let p = 1.0 + a.num_register_tokens as f64 + hw;
    let dino = s * a.dino.depth as f64 * blk(nd, a.dino.embed_dim as f64, a.dino.mlp_ratio);
    let frame = s * a.depth as f64 * blk(p, a.embed_dim as f64, a.mlp_ratio);
    let global = a.depth as f64 * blk(s * p, a.embed_dim as f64, a.mlp_ratio);
    let cam = cfg
        .camera_head
        .as_ref()
        .map_or(0.0, |c| c.num_iterations as f64 * c.trunk_depth as f64 * blk(s, c.dim_in as f64, c.mlp_ratio));
    dino + frame + global + cam
}

/// Timed repetitions of a VGGT case: `big` on large inputs, 7 on small ones (tens of
/// milliseconds each, where one slow run would otherwise set the median); the PyTorch scripts
/// get the same count (`cli_bench`).
/// `R2E_BENCH_REPS` overrides the count on both sides (for profiling one case at length).
pub fn reps_for(views: usize, h: usize, w: usize, big: usize) -> usize {
    reps_override().unwrap_or(if views * h * w > 300_000 { big } else { 7 })
}

/// Alternated rounds (ours, then PyTorch's) per case of a table with PyTorch beside it:
/// `R2E_BENCH_ROUNDS` if set to a positive count, else 3 for a small case and 1 for a large one.
pub fn rounds(small: bool) -> usize {
    let set = std::env::var("R2E_BENCH_ROUNDS").ok().and_then(|v| v.parse().ok()).filter(|&n: &usize| n > 0);
    set.unwrap_or(if small { 3 } else { 1 })
}

/// The timed repetitions `R2E_BENCH_REPS` asks for, if set to a positive count.
pub fn reps_override() -> Option<usize> {
    std::env::var("R2E_BENCH_REPS").ok().and_then(|v| v.parse().ok()).filter(|&n: &usize| n > 0)
}

/// (forward ms, peak MiB) of `model` on `views` random images of h×w.
pub fn vggt_forward<B: Backend>(
    model: &models::vggt::Vggt<B>,
    views: usize,
    h: usize,
    w: usize,
    dev: &B::Device,
) -> (f64, f64) {
    let x = Tensor::<B, 5>::random([1, views, 3, h, w], Distribution::Uniform(0.0, 1.0), dev);
    let _ = model.forward(x.clone()).depth.map(|d| d.into_data());
    reset_peak_rss();
    let ms = 1e3
        * time(0, reps_for(views, h, w, 3), || {
            let _ = model.forward(x.clone()).depth.map(|d| d.into_data());
        });
    (ms, peak_rss_mib())
}

/// (forward+backward ms, peak MiB), loss = mean depth + mean pose encoding.
pub fn vggt_forward_backward<B: AutodiffBackend>(
    model: &models::vggt::Vggt<B>,
    views: usize,
    h: usize,
    w: usize,
    dev: &B::Device,
) -> (f64, f64) {
    let x = Tensor::<B, 5>::random([1, views, 3, h, w], Distribution::Uniform(0.0, 1.0), dev);
    let step = || {
        // As the recon trainer does: the parameters' graphs joined first (`graph_join`).
        let _joined = crate::graph_join::join_parameters(model);
        let o = model.forward(x.clone());
        let loss = o.depth.expect("depth head").mean() + o.pose_enc_list.last().expect("camera head").clone().mean();
        let g = loss.backward();
        let _ = model.aggregator.patch_embed.patch_embed.proj.weight.grad(&g).map(|t| t.into_data());
    };
    step();
    reset_peak_rss();
    let ms = 1e3 * time(0, reps_for(views, h, w, 2), step);
    (ms, peak_rss_mib())
}

/// Forward ms of each part of `model` on `views` random images of h×w: DINO patch embedding,
/// the alternating blocks (aggregator minus DINO), camera head, depth head, point head.
pub fn vggt_parts<B: Backend>(
    model: &models::vggt::Vggt<B>,
    views: usize,
    h: usize,
    w: usize,
    dev: &B::Device,
) -> Vec<(&'static str, f64)> {
    let x = Tensor::<B, 5>::random([1, views, 3, h, w], Distribution::Uniform(0.0, 1.0), dev);
    let agg = model.aggregator.forward(x.clone());
    let flat = x.clone().reshape([views, 3, h, w]);
    let dino = 1e3
        * time(0, 3, || {
            let _ = model.aggregator.patch_embed.forward(flat.clone()).x_norm_patchtokens.into_data();
        });
    let all = 1e3
        * time(0, 3, || {
            let _ = model.aggregator.forward(x.clone()).tokens.last().map(|t| t.clone().into_data());
        });
    let mut rows = vec![("DINO patch embed", dino), ("frame/global blocks", all - dino)];
    if let Some(c) = &model.camera_head {
        rows.push((
            "camera head",
            1e3 * time(0, 3, || {
                let _ = c
                    .forward(agg.tokens.last().expect("the aggregator returns one token set per layer").clone())
                    .pop()
                    .map(|p| p.into_data());
            }),
        ));
    }
    for (name, head) in [("depth head", &model.depth_head), ("point head", &model.point_head)] {
        if let Some(d) = head {
            rows.push((
                name,
                1e3 * time(0, 3, || {
                    let _ = d.forward(&agg.tokens, h, w, agg.patch_start_idx).1.into_data();
                }),
            ));
        }
    }
    rows
}

/// A random training batch (`b` samples of `s` views at h×w, all pixels valid, sim samples).
pub fn random_recon_batch(b: usize, s: usize, h: usize, w: usize) -> crate::recon::gt::Batch {
    use rand::{Rng, SeedableRng};
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let n = b * s * h * w;
    let depths: Vec<f32> = (0..n).map(|_| r.gen_range(0.5..1.5)).collect();
    let pts: Vec<f32> = depths.iter().flat_map(|&d| [0.1 * d, -0.1 * d, d]).collect();
    crate::recon::gt::Batch {
        b,
        s,
        h,
        w,
        images: (0..3 * n).map(|_| r.gen_range(0.0..1.0)).collect(),
        depths,
        extrinsics: (0..b * s)
            .flat_map(|i| [1.0, 0.0, 0.0, 0.05 * i as f32, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
            .collect(),
        intrinsics: (0..b * s)
            .flat_map(|_| [w as f32, 0.0, w as f32 / 2.0, 0.0, w as f32, h as f32 / 2.0, 0.0, 0.0, 1.0])
            .collect(),
        cam_points: pts.clone(),
        world_points: pts,
        point_masks: vec![true; n],
        is_sim: vec![true; b],
    }
}
