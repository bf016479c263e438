//! Attention with its own backward for `Autodiff<Flex>` (the CPU training backend).
//!
//! burn 0.21's autodiff runs attention as the decomposed fallback (matmul, max, exp, sum,
//! divide over rank-4 broadcasts, each with its own backward), which on Flex costs 1.0 s for
//! the forward+backward of [3, 6, 782, 64] against 28 ms for our host forward. This node keeps
//! q, k, v and each row's log-sum-exp from the host forward, and the backward recomputes the
//! probabilities one 64-row block at a time (FlashAttention-style, nothing N×M is kept):
//!
//! `P = exp(s·QKᵀ − lse)`, `dV = Pᵀ dO`, `dP = dO Vᵀ`, `dS = P ⊙ (dP − rowsum(dO ⊙ O))`,
//! `dQ = s·dS K`, `dK = s·dSᵀ Q`.
//!
//! Other backends keep burn's path. The dispatch is a safe `Any` downcast, so the model code
//! stays generic over `B: Backend`.

use super::attention::{Dims, forward_kernel};
use super::buf::{HostView, SendPtr, flex_tensor, threads_for};
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorPrimitive};
use std::sync::Arc;

type AD = Autodiff<Flex>;

const ROWS: usize = 64;

/// `Some(out)` when `B` is `Autodiff<Flex>` with f32 tensors; otherwise the inputs come back.
pub fn try_sdpa<B: Backend>(
    q: Tensor<B, 4>,
    k: Tensor<B, 4>,
    v: Tensor<B, 4>,
) -> Result<Tensor<B, 3>, (Tensor<B, 4>, Tensor<B, 4>, Tensor<B, 4>)> {
    if q.dtype() != DType::F32 || k.dtype() != DType::F32 || v.dtype() != DType::F32 {
        return Err((q, k, v));
    }
    let (q, k, v) = super::downcast_qkv::<B, AD>(q, k, v)?;
    Ok(super::upcast::<AD, B, 3>(sdpa_autodiff(q, k, v)))
}

/// What the backward needs: the inputs (host buffers), the output and the row statistics.
#[derive(Clone, Debug)]
struct Saved {
    z: Dims,
    q: Arc<HostView>,
    k: Arc<HostView>,
    v: Arc<HostView>,
    o: Arc<HostView>,
    lse: Arc<Vec<f32>>,
}

#[derive(Debug)]
struct SdpaBackward;

impl Backward<Flex, 3> for SdpaBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad_out = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let z = s.z;
        let d_o = HostView::of::<3>(&grad_out);
        let (dq, dk, dv) = backward_kernel(&s.q, &s.k, &s.v, &s.o, &d_o, &s.lse, z);
        let [pq, pk, pv] = ops.parents;
        for (parent, g, len, w) in [(pq, dq, z.n, z.d), (pk, dk, z.m, z.d), (pv, dv, z.m, z.dv)] {
            if let Some(node) = parent {
                let id: NodeId = node.id;
                grads.register::<Flex>(id, flex_tensor(g, [z.b, z.h, len, w]));
            }
        }
    }
}

fn sdpa_autodiff(q: Tensor<AD, 4>, k: Tensor<AD, 4>, v: Tensor<AD, 4>) -> Tensor<AD, 3> {
    let z = Dims::of(&q, &k, &v);
    let (qa, ka, va) = (q.into_primitive().tensor(), k.into_primitive().tensor(), v.into_primitive().tensor());
    let inner = HostView::of::<4>;
    let (qh, kh, vh) = (inner(&qa.primitive), inner(&ka.primitive), inner(&va.primitive));
    let out = match SdpaBackward
        .prepare::<burn::backend::autodiff::checkpoint::strategy::NoCheckpointing>([
            qa.node.clone(),
            ka.node.clone(),
            va.node.clone(),
        ])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let mut lse = vec![0f32; z.b * z.h * z.n];
            let o = forward_kernel(&qh, &kh, &vh, z, Some(&mut lse));
            let prim = flex_tensor(o, [z.b, z.n, z.h * z.dv]);
            let o = Arc::new(HostView::of::<3>(&prim));
            prep.finish(Saved { z, q: Arc::new(qh), k: Arc::new(kh), v: Arc::new(vh), o, lse: Arc::new(lse) }, prim)
        }
        OpsKind::UnTracked(prep) => {
            let o = forward_kernel(&qh, &kh, &vh, z, None);
            prep.finish(flex_tensor(o, [z.b, z.n, z.h * z.dv]))
        }
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::activation::softmax;
    use burn::tensor::{Distribution, Tolerance};

    fn reference(q: Tensor<AD, 4>, k: Tensor<AD, 4>, v: Tensor<AD, 4>) -> Tensor<AD, 3> {
        let [b, h, n, d] = q.dims();
        let s = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (d as f64).sqrt());
        softmax(s, 3).matmul(v).swap_dims(1, 2).reshape([b, n, h * d])
    }

    #[test]
    fn gradients_match_burn_autodiff_of_the_written_out_attention() {
        let dev = Default::default();
        for (b, h, n, m, d) in [(2, 3, 70, 70, 16), (1, 2, 130, 9, 8), (1, 1, 1, 1, 4)] {
            let r = |len| Tensor::<AD, 4>::random([b, h, len, d], Distribution::Normal(0.0, 1.0), &dev).require_grad();
            let (q, k, v) = (r(n), r(m), r(m));
            let w = Tensor::<AD, 3>::random([b, n, h * d], Distribution::Normal(0.0, 1.0), &dev);
            let got = try_sdpa(q.clone(), k.clone(), v.clone()).expect("Autodiff<Flex> takes the host path");
            let want = reference(q.clone(), k.clone(), v.clone());
            got.clone().into_data().assert_approx_eq::<f32>(&want.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-5));
            let g1 = (got * w.clone()).sum().backward();
            let g2 = (want * w).sum().backward();
            for (name, t) in [("q", &q), ("k", &k), ("v", &v)] {
                let a = t.grad(&g1).unwrap_or_else(|| panic!("d{name}"));
                let e = t.grad(&g2).unwrap();
                a.into_data().assert_approx_eq::<f32>(&e.into_data(), Tolerance::rel_abs(1e-4, 1e-5));
            }
        }
    }

    #[test]
    fn other_backends_are_handed_back() {
        let dev = Default::default();
        let q = Tensor::<Flex, 4>::zeros([1, 1, 2, 4], &dev);
        assert!(try_sdpa(q.clone(), q.clone(), q).is_err());
    }
}
