//! `x·W + b` on `[rows, in]` views for Flex and `Autodiff<Flex>`, calling the GEMM crate on the
//! tensors' own storage and writing into an f32 buffer that becomes the output without a copy.
//!
//! Why not flex's `matmul`: burn-flex 0.21 allocates every matmul output as a zeroed `Vec<u8>`
//! and `Bytes::from_bytes_vec` then copies it into a 16-byte-aligned allocation — a memcpy of
//! the whole output, page faults included, on one thread before the GEMM runs. On the VGGT
//! blocks' k = 384 projections that halves the throughput (`train bench --what gemm`: 58–74
//! against 102–122 GFLOP/s for the same GEMM crate called directly). The bias is written into
//! the output first and the GEMM accumulates onto it.
//!
//! Backward (`Autodiff<Flex>`): `dx = dy·Wᵀ`, `dW = xᵀ·dy`, `db = Σ_rows dy`, each GEMM reading
//! the transposes through strides.

use super::buf::{HostView, flex_tensor, host_f32};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use std::sync::Arc;

type AD = Autodiff<Flex>;

/// `C[m, n] (+)= A·B` with A, B given by (row stride, column stride); on all cores.
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    n: usize,
    k: usize,
    c: &mut [f32],
    acc: bool,
    a: &[f32],
    sa: (isize, isize),
    b: &[f32],
    sb: (isize, isize),
) {
    assert!(c.len() >= m * n, "GEMM output of {} for {m}×{n}", c.len());
    // SAFETY: the callers pass a ≥ m×k and b ≥ k×n elements under the given strides (checked by
    // the slice lengths they take), c is m×n row-major; all live for the call.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            acc,
            a.as_ptr(),
            sa.1,
            sa.0,
            b.as_ptr(),
            sb.1,
            sb.0,
            if acc { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            // One thread below ~7 M multiply-adds, where waking the pool costs more (flex's own
            // threshold).
            if m * n * k < 192 * 192 * 192 { gemm::Parallelism::None } else { gemm::Parallelism::Rayon(0) },
        )
    }
}

/// `x·W + b` on host buffers: `x` `[m, k]`, `w` `[k, n]`, `b` `[n]`.
fn forward(x: &[f32], w: &[f32], b: Option<&[f32]>, (m, k, n): (usize, usize, usize)) -> Vec<f32> {
    let mut y = match b {
        Some(b) => b.repeat(m),
        None => vec![0f32; m * n],
    };
    gemm(m, n, k, &mut y, b.is_some(), &x[..m * k], (k as isize, 1), &w[..k * n], (n as isize, 1));
    y
}

/// Flex: `x` `[m, k]`, `w` `[k, n]`, optional bias `[n]`.
pub(crate) fn linear_flex(x: Tensor<Flex, 2>, w: Tensor<Flex, 2>, b: Option<Tensor<Flex, 1>>) -> Tensor<Flex, 2> {
    let ([m, k], n) = (x.dims(), w.dims()[1]);
    let (xp, wp) = (x.into_primitive().tensor(), w.into_primitive().tensor());
    let (xv, wv) = (HostView::of::<2>(&xp), HostView::of::<2>(&wp));
    let bv = b.map(host_f32);
    let y = forward(&xv[..m * k], &wv[..k * n], bv.as_deref(), (m, k, n));
    Tensor::from_primitive(TensorPrimitive::Float(flex_tensor(y, [m, n])))
}

#[derive(Debug)]
struct LinearBackward;

#[derive(Clone)]
struct Saved {
    dims: (usize, usize, usize),
    x: Arc<HostView>,
    w: Arc<HostView>,
}

impl std::fmt::Debug for Saved {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "linear {:?}", self.dims)
    }
}

impl Backward<Flex, 3> for LinearBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy_p = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let (m, k, n) = s.dims;
        let dyv = HostView::of::<2>(&dy_p);
        let dy = &dyv[..m * n];
        let [px, pw, pb] = ops.parents;
        if let Some(node) = px {
            // dx [m, k] = dy [m, n] · Wᵀ, Wᵀ[j, i] = W[i, j]: strides (1, n).
            let mut dx = vec![0f32; m * k];
            gemm(m, k, n, &mut dx, false, dy, (n as isize, 1), &s.w[..k * n], (1, n as isize));
            grads.register::<Flex>(node.id, flex_tensor(dx, [m, k]));
        }
        if let Some(node) = pw {
            // dW [k, n] = xᵀ · dy, xᵀ[i, r] = x[r, i]: strides (1, k).
            let mut dw = vec![0f32; k * n];
            gemm(k, n, m, &mut dw, false, &s.x[..m * k], (1, k as isize), dy, (n as isize, 1));
            grads.register::<Flex>(node.id, flex_tensor(dw, [k, n]));
        }
        if let Some(node) = pb {
            let mut db = vec![0f32; n];
            for row in dy.chunks_exact(n) {
                for (d, g) in db.iter_mut().zip(row) {
                    *d += g;
                }
            }
            grads.register::<Flex>(node.id, flex_tensor(db, [n]));
        }
    }
}

/// `Autodiff<Flex>`: one node with the host backward. Without a bias its parent slot holds a
/// constant zero bias (untracked: it takes no gradient).
pub(crate) fn linear_ad(x: Tensor<AD, 2>, w: Tensor<AD, 2>, b: Option<Tensor<AD, 1>>) -> Tensor<AD, 2> {
    let ([m, k], n) = (x.dims(), w.dims()[1]);
    let b = b.unwrap_or_else(|| Tensor::zeros([n], &x.device()));
    let (xa, wa, ba) = (x.into_primitive().tensor(), w.into_primitive().tensor(), b.into_primitive().tensor());
    let (xv, wv) = (HostView::of::<2>(&xa.primitive), HostView::of::<2>(&wa.primitive));
    let bv = host_f32(Tensor::<Flex, 1>::from_primitive(TensorPrimitive::Float(ba.primitive.clone())));
    let y = forward(&xv[..m * k], &wv[..k * n], Some(&bv), (m, k, n));
    let out = flex_tensor(y, [m, n]);
    let out = match LinearBackward
        .prepare::<NoCheckpointing>([xa.node.clone(), wa.node.clone(), ba.node.clone()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(Saved { dims: (m, k, n), x: Arc::new(xv), w: Arc::new(wv) }, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::{Distribution, Tolerance};

    /// `leaf` used as is or transposed (a non-contiguous input, which goes through the copy).
    fn grads_match(l: &Linear<AD>, leaf: Tensor<AD, 2>, transposed: bool) {
        let dev = Default::default();
        // Each graph built just before its backward (see modulate_tests).
        let x = || if transposed { leaf.clone().transpose() } else { leaf.clone() };
        let r = Tensor::<AD, 2>::random([x().dims()[0], l.weight.dims()[1]], Distribution::Normal(0.0, 1.0), &dev);
        let y = crate::nn::fast::linear(l, x());
        let ga = (y.clone() * r.clone()).sum().backward();
        let plain = l.forward(x());
        y.into_data().assert_approx_eq::<f32>(&plain.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        let gb = (plain * r).sum().backward();
        let close = |a: Tensor<Flex, 2>, b: Tensor<Flex, 2>| {
            a.into_data().assert_approx_eq::<f32>(&b.into_data(), Tolerance::rel_abs(1e-5, 1e-5))
        };
        close(leaf.grad(&ga).expect("dx"), leaf.grad(&gb).expect("dx"));
        close(l.weight.grad(&ga).expect("dW"), l.weight.grad(&gb).expect("dW"));
        if let Some(b) = &l.bias {
            let (a, b) = (b.grad(&ga).expect("db"), b.grad(&gb).expect("db"));
            close(a.unsqueeze(), b.unsqueeze());
        }
    }

    #[test]
    fn linear_on_storage_matches_burn_with_gradients() {
        let dev = Default::default();
        for bias in [true, false] {
            let l: Linear<AD> = LinearConfig::new(24, 40).with_bias(bias).init(&dev);
            let x = Tensor::<AD, 2>::random([37, 24], Distribution::Normal(0.0, 2.0), &dev).require_grad();
            grads_match(&l, x, false);
            let xt = Tensor::<AD, 2>::random([24, 37], Distribution::Normal(0.0, 2.0), &dev).require_grad();
            grads_match(&l, xt, true);
        }
        // Flex itself, with a bias.
        let l: Linear<Flex> = LinearConfig::new(24, 40).init(&dev);
        let x = Tensor::<Flex, 2>::random([37, 24], Distribution::Normal(0.0, 2.0), &dev);
        crate::nn::fast::linear(&l, x.clone())
            .into_data()
            .assert_approx_eq::<f32>(&l.forward(x).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
    }
}
