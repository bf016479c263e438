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
    median((0..reps).map(|_| {
        let t = Instant::now();
        f();
        t.elapsed().as_secs_f64()
    }).collect())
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
