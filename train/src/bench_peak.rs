//! `train bench --what gemm [--torch PYTHON]`: the machine's FP32 multiply-add peak, measured
//! (every core runs independent FMA chains: AVX-512 where the CPU has it, else AVX2 + FMA), and
//! the backend's matmul on the transformer blocks' shapes as GFLOP/s and % of that peak, beside
//! the path the models' linear layers take (`host::linear` on flex), the GEMM crate called
//! directly, a second pure-Rust GEMM (`matrixmultiply`) as the candidate, and PyTorch's on the
//! same shapes (`scripts/torch_gemm.py`) when a Python is given.

use anyhow::{Context, Result};
use burn::prelude::*;
use burn::tensor::Distribution;
use std::path::PathBuf;
use std::time::Instant;

/// The shapes `(m, k, n)`: VGGT-mid blocks (3 × 782 tokens, 384-d: qkv, MLP in, MLP out) and a
/// `r2e2r_2b` block at 1584 tokens (2048-d: a projection, MLP in).
pub const SHAPES: &[(usize, usize, usize)] =
    &[(2346, 384, 1152), (2346, 384, 1536), (2346, 1536, 384), (1584, 2048, 2048), (1584, 2048, 8192)];

/// GFLOP/s of the FP32 FMA peak over all cores: the best of five runs of all cores at once
/// (a shared virtual machine's throughput moves by tens of per cent between runs).
pub fn fp32_peak_gflops() -> f64 {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let once = || -> f64 {
        std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads).map(|_| s.spawn(fma_thread_gflops)).collect();
            hs.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
        })
    };
    (0..5).map(|_| once()).fold(0.0, f64::max)
}

fn fma_thread_gflops() -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        let avx512 = std::arch::is_x86_feature_detected!("avx512f");
        let avx2 = std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
        let run = |iters: usize| -> f64 {
            // SAFETY: each kernel runs only where its CPU features were detected above.
            match (avx512, avx2) {
                (true, _) => unsafe { x86::fma512(iters) },
                (false, true) => unsafe { x86::fma256(iters) },
                _ => f64::NAN,
            }
        };
        run(2_000_000);
        let t = Instant::now();
        let flops = run(60_000_000);
        flops / t.elapsed().as_secs_f64() / 1e9
    }
    #[cfg(not(target_arch = "x86_64"))]
    f64::NAN
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;
    use std::hint::black_box;

    /// 12 independent chains of 16-wide FMAs (enough to cover 2 ports × 4 cycles of latency).
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma512(iters: usize) -> f64 {
        let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); 12];
        for _ in 0..iters {
            for r in acc.iter_mut() {
                *r = _mm512_fmadd_ps(*r, a, b);
            }
        }
        black_box(acc);
        (iters * 12 * 16 * 2) as f64
    }

    /// As `fma512`, 8-wide.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma256(iters: usize) -> f64 {
        let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); 12];
        for _ in 0..iters {
            for r in acc.iter_mut() {
                *r = _mm256_fmadd_ps(*r, a, b);
            }
        }
        black_box(acc);
        (iters * 12 * 8 * 2) as f64
    }
}

/// GFLOP/s of one `[m, k]·[k, n]` f32 product on `B`: the backend's `matmul`, or with `layers`
/// the path the models' linear layers take (`models::nn::host::linear`, output allocation
/// included; burn's matmul where it does not apply). The best of 7 after a warm-up (and the
/// median).
pub fn gemm_gflops<B: Backend>(dev: &B::Device, (m, k, n): (usize, usize, usize), layers: bool) -> (f64, f64) {
    let a = Tensor::<B, 2>::random([m, k], Distribution::Normal(0.0, 1.0), dev);
    let b = Tensor::<B, 2>::random([k, n], Distribution::Normal(0.0, 1.0), dev);
    let run = || {
        let t = Instant::now();
        let y = if layers {
            models::nn::host::linear(a.clone(), b.clone(), None).unwrap_or_else(|(x, w, _)| x.matmul(w))
        } else {
            a.clone().matmul(b.clone())
        };
        drop(y);
        let _ = B::sync(dev);
        t.elapsed().as_secs_f64()
    };
    run();
    let s: Vec<f64> = (0..7).map(|_| run()).collect();
    let flops = 2.0 * (m * k * n) as f64 / 1e9;
    (flops / s.iter().copied().fold(f64::INFINITY, f64::min), flops / train::bench::median(s))
}

/// GFLOP/s of the `matrixmultiply` crate (a second pure-Rust GEMM, on all cores through its
/// `threading` feature) on host buffers into a preallocated output: the best of 7.
fn matrixmultiply_gflops((m, k, n): (usize, usize, usize)) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.1 - 0.6).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
    let mut c = vec![0f32; m * n];
    let mut run = || {
        let t = Instant::now();
        // SAFETY: a is m×k, b is k×n, c is m×n, all row-major (row stride, column stride 1).
        unsafe {
            matrixmultiply::sgemm(
                m,
                k,
                n,
                1.0,
                a.as_ptr(),
                k as isize,
                1,
                b.as_ptr(),
                n as isize,
                1,
                0.0,
                c.as_mut_ptr(),
                n as isize,
                1,
            )
        };
        std::hint::black_box(&c);
        t.elapsed().as_secs_f64()
    };
    run();
    let best = (0..7).map(|_| run()).fold(f64::INFINITY, f64::min);
    2.0 * (m * k * n) as f64 / best / 1e9
}

fn torch_gflops(py: &str, dtype: &str) -> Result<Vec<f64>> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_gemm.py");
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).to_string();
    let shapes: Vec<String> = SHAPES.iter().map(|(m, k, n)| format!("{m}x{k}x{n}")).collect();
    let out = train::bench::torch_command(py)
        .arg(&script)
        .args(["--threads", &threads, "--dtype", dtype])
        .args(&shapes)
        .output()
        .with_context(|| format!("running {py} {}", script.display()))?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value =
        serde_json::from_str(line.trim()).with_context(|| format!("torch_gemm printed {line:?}"))?;
    Ok(v["gflops"]
        .as_array()
        .context("torch_gemm: no gflops")?
        .iter()
        .map(|g| g.as_f64().unwrap_or(f64::NAN))
        .collect())
}

/// The table of `--what gemm`.
pub fn table<B: Backend>(dev: &B::Device, name: &str, torch: Option<&str>) -> Result<()> {
    let peak = fp32_peak_gflops();
    println!("FP32 FMA peak, measured on all cores: {peak:.1} GFLOP/s\n");
    let t = torch.map(|py| torch_gflops(py, "f32")).transpose()?;
    let extra = if t.is_some() { " PyTorch GFLOP/s (best) | PyTorch % of peak |" } else { "" };
    println!(
        "| backend | m × k × n | matmul GFLOP/s (best) | median | % of peak | layers' linear GFLOP/s (best) | median | \
         % of peak | GEMM crate direct | matrixmultiply |{extra}"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|{}", if t.is_some() { "---|---|" } else { "" });
    let pct = |g: f64| 100.0 * g / peak;
    for (i, &s) in SHAPES.iter().enumerate() {
        let (g, med) = gemm_gflops::<B>(dev, s, false);
        let (l, lmed) = gemm_gflops::<B>(dev, s, true);
        let direct = models::nn::host::direct_gemm_gflops(s.0, s.1, s.2).map_or("–".into(), |g| format!("{g:.1}"));
        let mm = matrixmultiply_gflops(s);
        let extra = t.as_ref().map_or(String::new(), |t| format!(" {:.1} | {:.0} % |", t[i], pct(t[i])));
        println!(
            "| {name} | {} × {} × {} | {g:.1} | {med:.1} | {:.0} % | {l:.1} | {lmed:.1} | {:.0} % | {direct} | {mm:.1} |{extra}",
            s.0,
            s.1,
            s.2,
            pct(g),
            pct(l)
        );
    }
    println!();
    Ok(())
}

/// The table of `--what gemm-bf16`: the bf16 linear layer on Flex (the AVX-512 BF16 GEMM where
/// the CPU has it, else f32 on converted copies) beside PyTorch's bf16 matmul.
pub fn table_bf16(torch: Option<&str>) -> Result<()> {
    let t = torch.map(|py| torch_gflops(py, "bf16")).transpose()?;
    println!(
        "| m × k × n | flex bf16 linear GFLOP/s (best) | PyTorch bf16 matmul GFLOP/s (best) | flex time / PyTorch time |"
    );
    println!("|---|---|---|---|");
    for (i, &(m, k, n)) in SHAPES.iter().enumerate() {
        let g = models::nn::host::bf16_linear_gflops(m, k, n).map_or("–".into(), |g| format!("{g:.1}"));
        let (tg, r) = t.as_ref().map_or(("–".into(), "–".into()), |t| {
            let ours = models::nn::host::bf16_linear_gflops(m, k, n).unwrap_or(f64::NAN);
            (format!("{:.1}", t[i]), format!("{:.2}", t[i] / ours))
        });
        println!("| {m} × {k} × {n} | {g} | {tg} | {r} |");
    }
    println!();
    Ok(())
}
