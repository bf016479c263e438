//! Scaled dot-product attention for host-memory backends without autodiff (Flex, NdArray).
//!
//! Flex's fused attention tiles the keys by 64, which keeps its GEMMs small: 190 ms for
//! [1, 6, 2346, 64] on 2 cores, 44 GFLOP/s. Here each job takes a block of query rows of one
//! head, computes the whole score block with one GEMM (`gemm`, the crate Flex itself uses),
//! a softmax with a vectorisable `exp`, and the output with a second GEMM whose rows are
//! divided by the softmax sums at the end. The output is written straight into the
//! `[B, N, H·D]` token layout the projection reads, so no transpose follows.
//!
//! Same maths as `softmax(q·kᵀ/√d)·v`; the test compares with burn's attention.

#[cfg(feature = "flex")]
use super::buf::host_view;
use super::pool::{SendPtr, threads_for};
#[cfg(feature = "flex")]
use burn::prelude::*;

/// Query rows per job: the score block `ROWS × N` stays within a core's L2 for N ≲ 4000.
const ROWS: usize = 64;

/// Sizes of one attention call: batch, heads, query and key lengths, head widths.
#[derive(Clone, Copy, Debug)]
pub struct Dims {
    pub b: usize,
    pub h: usize,
    pub n: usize,
    pub m: usize,
    pub d: usize,
    pub dv: usize,
}

impl Dims {
    #[cfg(feature = "flex")]
    pub fn of<B: Backend>(q: &Tensor<B, 4>, k: &Tensor<B, 4>, v: &Tensor<B, 4>) -> Self {
        let [b, h, n, d] = q.dims();
        Dims { b, h, n, m: k.dims()[2], d, dv: v.dims()[3] }
    }
    pub fn scale(&self) -> f32 {
        1.0 / (self.d as f32).sqrt()
    }
}

/// q, k: `[B, H, N, D]`, v: `[B, H, M, Dv]` → `[B, N, H·Dv]`.
#[cfg(feature = "flex")]
pub(crate) fn host_sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Tensor<B, 3> {
    let dev = q.device();
    let z = Dims::of(&q, &k, &v);
    let out = forward_kernel(&host_view(q), &host_view(k), &host_view(v), z, None);
    Tensor::<B, 3>::from_data(
        burn::tensor::TensorData::new(out, [z.b, z.n, z.h * z.dv]),
        (&dev, burn::tensor::DType::F32),
    )
}

/// Forward on host buffers (`q` `[B,H,N,D]`, `k` `[B,H,M,D]`, `v` `[B,H,M,Dv]`, contiguous);
/// returns the output in token layout `[B, N, H·Dv]`, and fills `lse` `[B·H·N]` with each
/// row's log-sum-exp of the scaled scores when given (the backward's softmax statistics).
pub(crate) fn forward_kernel(q: &[f32], k: &[f32], v: &[f32], z: Dims, lse: Option<&mut [f32]>) -> Vec<f32> {
    let Dims { b, h, n, m, d, dv } = z;
    // The raw-pointer loops below rely on these lengths.
    assert!(
        q.len() == b * h * n * d && k.len() == b * h * m * d && v.len() == b * h * m * dv,
        "attention buffers do not match {z:?}"
    );
    assert!(lse.as_ref().is_none_or(|l| l.len() == b * h * n), "lse buffer does not match {z:?}");
    let mut out = vec![0f32; b * n * h * dv];
    let scale = z.scale();
    let jobs: Vec<(usize, usize)> = (0..b * h).flat_map(|bh| (0..n).step_by(ROWS).map(move |r| (bh, r))).collect();
    let threads = threads_for(jobs.len());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let dst = SendPtr(out.as_mut_ptr());
    let lse = lse.map(|l| {
        assert_eq!(l.len(), b * h * n);
        SendPtr(l.as_mut_ptr())
    });
    rayon::scope(|s| {
        for _ in 0..threads {
            let (jobs, next, dst, lse) = (&jobs, &next, &dst, &lse);
            s.spawn(move |_| {
                let mut scores = vec![0f32; ROWS * m];
                let mut sums = vec![0f32; ROWS];
                loop {
                    let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(bh, r0)) = jobs.get(j) else { break };
                    let rows = ROWS.min(n - r0);
                    let (bb, hh) = (bh / h, bh % h);
                    let qp = &q[(bh * n + r0) * d..];
                    let kp = &k[bh * m * d..];
                    let vp = &v[bh * m * dv..];
                    // SAFETY: every pointer addresses a live buffer of the stated shape; jobs
                    // write disjoint (batch, head, row) cells of `out` and `lse`.
                    unsafe {
                        // scores[rows, m] = scale · q[rows, d] · kᵀ[d, m]
                        gemm::gemm(
                            rows,
                            m,
                            d,
                            scores.as_mut_ptr(),
                            1,
                            m as isize,
                            false,
                            qp.as_ptr(),
                            1,
                            d as isize,
                            kp.as_ptr(),
                            d as isize,
                            1,
                            0.0,
                            scale,
                            false,
                            false,
                            false,
                            gemm::Parallelism::None,
                        );
                    }
                    for (i, (row, sum)) in scores.chunks_mut(m).take(rows).zip(sums.iter_mut()).enumerate() {
                        let (mx, s) = softmax_unnormalised(row);
                        *sum = s;
                        if let Some(l) = lse {
                            // SAFETY: bh·n + r0 + i < b·h·n = lse.len() (asserted); only this
                            // job writes row r0 + i of head bh.
                            unsafe { *l.0.add(bh * n + r0 + i) = mx + s.ln() };
                        }
                    }
                    // SAFETY: the offset is row r0 of head hh of batch bb inside `out` (b·n·h·dv).
                    let o = unsafe { dst.0.add(((bb * n + r0) * h + hh) * dv) };
                    // SAFETY: `rows` rows of dv values at stride h·dv from `o` stay inside `out`
                    // and belong to this job's (batch, head, row block) only.
                    unsafe {
                        // out[rows, dv] = p[rows, m] · v[m, dv], rows strided by H·Dv
                        gemm::gemm(
                            rows,
                            dv,
                            m,
                            o,
                            1,
                            (h * dv) as isize,
                            false,
                            scores.as_ptr(),
                            1,
                            m as isize,
                            vp.as_ptr(),
                            1,
                            dv as isize,
                            0.0,
                            1.0,
                            false,
                            false,
                            false,
                            gemm::Parallelism::None,
                        );
                        for (i, &sum) in sums.iter().enumerate().take(rows) {
                            let row = std::slice::from_raw_parts_mut(o.add(i * h * dv), dv);
                            let inv = 1.0 / sum;
                            row.iter_mut().for_each(|x| *x *= inv);
                        }
                    }
                }
            });
        }
    });
    out
}

/// In place `exp(x − max)`; returns (max, sum). Compiled for AVX-512 / AVX2 where the CPU has
/// them (the loop vectorises), baseline otherwise.
pub(crate) fn softmax_unnormalised(row: &mut [f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected at run time.
            return unsafe { softmax_avx512(row) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the features were detected at run time.
            return unsafe { softmax_avx2(row) };
        }
    }
    softmax_generic(row)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn softmax_avx512(row: &mut [f32]) -> (f32, f32) {
    softmax_generic(row)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softmax_avx2(row: &mut [f32]) -> (f32, f32) {
    softmax_generic(row)
}

#[inline(always)]
fn softmax_generic(row: &mut [f32]) -> (f32, f32) {
    // Lane-wise max and sum over 16 accumulators, so that both loops vectorise (a single f32
    // accumulator would force a sequential reduction).
    let mut mx = [f32::NEG_INFINITY; 16];
    let mut chunks = row.chunks_exact(16);
    for c in &mut chunks {
        for (m, &x) in mx.iter_mut().zip(c) {
            *m = m.max(x);
        }
    }
    let mx = chunks.remainder().iter().copied().fold(mx.iter().copied().fold(f32::NEG_INFINITY, f32::max), f32::max);
    for x in row.iter_mut() {
        *x = exp_f32(*x - mx);
    }
    let mut acc = [0f32; 16];
    let mut chunks = row.chunks_exact(16);
    for c in &mut chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    (mx, acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>())
}

/// exp for x ≤ 0 by range reduction x = k·ln2 + r, |r| ≤ ln2/2, and a degree-6 polynomial in r
/// (relative error ~2 ulp); flushes to 0 below −87.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.max(-87.0);
    // Round x/ln2 to nearest with the 1.5·2²³ trick (vectorises without SSE4.1 `round`); the
    // sum's low mantissa bits are then k itself, so 2^k is built by integer ops on those bits
    // (`kf as i32`, a saturating cast, compiled to one scalar conversion per lane: the
    // attention forward spent 31 % of its time in this function).
    let kb = x * std::f32::consts::LOG2_E + 12_582_912.0;
    let kf = kb - 12_582_912.0;
    let r = x - kf * 0.693_145_75 - kf * 1.428_606_8e-6;
    let mut p = 1.0 / 720.0_f32;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let k = kb.to_bits().wrapping_sub(12_582_912f32.to_bits()); // k mod 2³², |k| ≤ 127
    p * f32::from_bits(k.wrapping_add(127) << 23)
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::tensor::module::attention;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn exp_is_accurate_on_the_softmax_range() {
        let mut worst = 0f64;
        for i in 0..=870_000 {
            let x = -(i as f32) * 1e-4;
            let r = (x as f64).exp();
            worst = worst.max(((exp_f32(x) as f64 - r) / r).abs());
        }
        assert!(worst < 5e-7, "max relative error {worst:e}");
    }

    #[test]
    fn matches_burn_attention_for_odd_sizes() {
        let dev = Default::default();
        for (b, h, n, m, d) in [(2, 3, 70, 70, 16), (1, 2, 5, 131, 8), (1, 1, 1, 1, 4)] {
            let q = Tensor::<Flex, 4>::random([b, h, n, d], Distribution::Normal(0.0, 1.0), &dev);
            let k = Tensor::<Flex, 4>::random([b, h, m, d], Distribution::Normal(0.0, 1.0), &dev);
            let v = Tensor::<Flex, 4>::random([b, h, m, d], Distribution::Normal(0.0, 1.0), &dev);
            let want = attention(q.clone(), k.clone(), v.clone(), None, None, Default::default())
                .swap_dims(1, 2)
                .reshape([b, n, h * d]);
            // strided inputs as the attention layer passes them
            let got = host_sdpa(q.swap_dims(1, 2).swap_dims(1, 2), k, v);
            got.into_data().assert_approx_eq::<f32>(&want.into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        }
    }
}
