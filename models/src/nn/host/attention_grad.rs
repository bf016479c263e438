//! Attention with its own backward for `Autodiff<Flex>` (the CPU training backend); the
//! backward's kernel is `attention_bwd`.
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
use super::attention_bwd::backward_kernel;
use super::buf::{HostView, flex_tensor};
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorPrimitive};
use std::sync::Arc;

type AD = Autodiff<Flex>;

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
