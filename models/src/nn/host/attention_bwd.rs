//! The attention backward on host buffers (backend-free; `attention_grad` runs it for
//! `Autodiff<Flex>`, `nn::tch::sdpa` for `Autodiff<LibTorch>` on CPU). The probabilities are
//! recomputed one 64-row block at a time (FlashAttention-style, nothing N×M is kept):
//!
//! `P = exp(s·QKᵀ − lse)`, `dV = Pᵀ dO`, `dP = dO Vᵀ`, `dS = P ⊙ (dP − rowsum(dO ⊙ O))`,
//! `dQ = s·dS K`, `dK = s·dSᵀ Q`.

use super::attention::Dims;
use super::pool::{SendPtr, threads_for};

const ROWS: usize = 64;

/// Gradients w.r.t. q `[B,H,N,D]`, k `[B,H,M,D]`, v `[B,H,M,Dv]` from `d_o` in token layout.
pub(crate) fn backward_kernel(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    o: &[f32],
    d_o: &[f32],
    lse: &[f32],
    z: Dims,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let Dims { b, h, n, m, d, dv } = z;
    // The raw-pointer loops below rely on these lengths.
    assert!(
        q.len() == b * h * n * d && k.len() == b * h * m * d && v.len() == b * h * m * dv,
        "attention buffers do not match {z:?}"
    );
    assert!(
        o.len() == b * n * h * dv && d_o.len() == o.len() && lse.len() == b * h * n,
        "attention output/statistics do not match {z:?}"
    );
    let scale = z.scale();
    let (mut dq, mut dk, mut dvv) = (vec![0f32; b * h * n * d], vec![0f32; b * h * m * d], vec![0f32; b * h * m * dv]);
    let heads = b * h;
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (pq, pk, pv) = (SendPtr(dq.as_mut_ptr()), SendPtr(dk.as_mut_ptr()), SendPtr(dvv.as_mut_ptr()));
    rayon::scope(|s| {
        for _ in 0..threads_for(heads) {
            let (next, pq, pk, pv) = (&next, &pq, &pk, &pv);
            s.spawn(move |_| {
                let mut p = vec![0f32; ROWS * m];
                let mut dp = vec![0f32; ROWS * m];
                loop {
                    let bh = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if bh >= heads {
                        break;
                    }
                    let (bb, hh) = (bh / h, bh % h);
                    let kp = k[bh * m * d..].as_ptr();
                    let vp = v[bh * m * dv..].as_ptr();
                    // SAFETY: one job per head; it writes only that head's slices of dq, dk, dv.
                    let (dqh, dkh, dvh) =
                        unsafe { (pq.0.add(bh * n * d), pk.0.add(bh * m * d), pv.0.add(bh * m * dv)) };
                    for r0 in (0..n).step_by(ROWS) {
                        let rows = ROWS.min(n - r0);
                        let qp = q[(bh * n + r0) * d..].as_ptr();
                        let tok = ((bb * n + r0) * h + hh) * dv; // first row of this block in token layout
                        let (dop, op) = (d_o[tok..].as_ptr(), &o[tok..]);
                        let rs_tok = (h * dv) as isize;
                        let acc = r0 > 0;
                        // SAFETY: q/k rows of this head and the rows×m scratch `p` (lengths
                        // asserted on entry).
                        unsafe {
                            gemm::gemm(
                                rows,
                                m,
                                d,
                                p.as_mut_ptr(),
                                1,
                                m as isize,
                                false,
                                qp,
                                1,
                                d as isize,
                                kp,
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
                        for (i, row) in p.chunks_mut(m).take(rows).enumerate() {
                            exp_shifted(row, lse[bh * n + r0 + i]);
                        }
                        // SAFETY: dV of this head (m·dv from dvh), dO rows of this block at stride
                        // h·dv inside `d_o`, the scratch `dp`; no other job touches dvh.
                        unsafe {
                            // dV[m, dv] (+)= Pᵀ · dO
                            gemm::gemm(
                                m,
                                dv,
                                rows,
                                dvh,
                                1,
                                dv as isize,
                                acc,
                                p.as_ptr(),
                                m as isize,
                                1,
                                dop,
                                1,
                                rs_tok,
                                1.0,
                                1.0,
                                false,
                                false,
                                false,
                                gemm::Parallelism::None,
                            );
                            // dP[rows, m] = dO · Vᵀ
                            gemm::gemm(
                                rows,
                                m,
                                dv,
                                dp.as_mut_ptr(),
                                1,
                                m as isize,
                                false,
                                dop,
                                1,
                                rs_tok,
                                vp,
                                dv as isize,
                                1,
                                0.0,
                                1.0,
                                false,
                                false,
                                false,
                                gemm::Parallelism::None,
                            );
                        }
                        for i in 0..rows {
                            let off = i * h * dv;
                            let di: f32 = (0..dv).map(|c| d_o[tok + off + c] * op[off + c]).sum();
                            let (pr, dr) = (&p[i * m..(i + 1) * m], &mut dp[i * m..(i + 1) * m]);
                            for (g, &pp) in dr.iter_mut().zip(pr) {
                                *g = pp * (*g - di);
                            }
                        }
                        // SAFETY: rows r0… of this head's dQ and all of its dK (this job's only).
                        unsafe {
                            // dQ[rows, d] = s · dS · K
                            gemm::gemm(
                                rows,
                                d,
                                m,
                                dqh.add(r0 * d),
                                1,
                                d as isize,
                                false,
                                dp.as_ptr(),
                                1,
                                m as isize,
                                kp,
                                1,
                                d as isize,
                                0.0,
                                scale,
                                false,
                                false,
                                false,
                                gemm::Parallelism::None,
                            );
                            // dK[m, d] (+)= s · dSᵀ · Q
                            gemm::gemm(
                                m,
                                d,
                                rows,
                                dkh,
                                1,
                                d as isize,
                                acc,
                                dp.as_ptr(),
                                m as isize,
                                1,
                                qp,
                                1,
                                d as isize,
                                1.0,
                                scale,
                                false,
                                false,
                                false,
                                gemm::Parallelism::None,
                            );
                        }
                    }
                }
            });
        }
    });
    (dq, dk, dvv)
}

/// In place `exp(x − shift)` (vectorised where the CPU allows).
fn exp_shifted(row: &mut [f32], shift: f32) {
    #[inline(always)]
    fn go(row: &mut [f32], shift: f32) {
        for x in row.iter_mut() {
            *x = super::attention::exp_f32(*x - shift);
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(row: &mut [f32], shift: f32) {
            go(row, shift)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(row: &mut [f32], shift: f32) {
            go(row, shift)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected at run time.
            return unsafe { avx512(row, shift) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the features were detected at run time.
            return unsafe { avx2(row, shift) };
        }
    }
    go(row, shift)
}
