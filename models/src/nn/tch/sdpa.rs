//! Attention with libtorch's own backward for `Autodiff<LibTorch>` (the `tch` training backend).
//!
//! burn 0.21's autodiff runs attention as the decomposed fallback on every backend (full N×M
//! score matrices, each op with its own backward node), which made the tch VGGT forward+backward
//! 2× PyTorch's and 1.8× its memory. Here the forward is libtorch's
//! `scaled_dot_product_attention` recorded by libtorch's autograd on detached leaf copies of
//! q, k, v; the node keeps that small graph (libtorch saves what its kernel needs: on CPU the
//! flash kernel's output and log-sum-exp), and the backward runs libtorch's backward of it with
//! the incoming gradient. So the kernels, memory and numerics are exactly what PyTorch uses on
//! the same device (flash on CPU, flash / memory-efficient on CUDA), with one code path for all
//! devices.
//!
//! Other backends keep burn's path; the dispatch is a safe `Any` downcast.

use crate::nn::host::{Qkv, downcast_qkv, upcast};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::backend::{Autodiff, LibTorch};
use burn::prelude::*;
use burn::tensor::{DType, TensorPrimitive};

type T = LibTorch;
type AD = Autodiff<T>;

/// `Ok(out)` in token layout `[B, N, H·Dv]`: on `LibTorch` through the host kernels
/// (`host_sdpa`, f32 CPU tensors when the gemm crate runs the linears), on `Autodiff<LibTorch>`
/// through them or libtorch's attention with its backward (f32, bf16, f16); otherwise the inputs
/// come back.
pub fn try_sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Result<Tensor<B, 3>, Qkv<B>> {
    let float = |t: &Tensor<B, 4>| matches!(t.dtype(), DType::F32 | DType::BF16 | DType::F16);
    if !(float(&q) && float(&k) && float(&v)) {
        return Err((q, k, v));
    }
    // Plain LibTorch: the host kernels where they apply, else burn's (libtorch's) attention.
    let (q, k, v) = match downcast_qkv::<B, T>(q, k, v) {
        Ok((q, k, v)) => {
            return super::host_sdpa::plain(q, k, v)
                .map(upcast::<T, B, 3>)
                .map_err(|(q, k, v)| (upcast(q), upcast(k), upcast(v)));
        }
        Err(t) => t,
    };
    let (q, k, v) = downcast_qkv::<B, AD>(q, k, v)?;
    let (q, k, v) = match super::host_sdpa::autodiff(q, k, v) {
        Ok(o) => return Ok(upcast::<AD, B, 3>(o)),
        Err(t) => t,
    };
    let [b, h, n, _] = q.dims();
    let dv = v.dims()[3];
    let out = sdpa_autodiff(q, k, v).swap_dims(1, 2).reshape([b, n, h * dv]);
    Ok(upcast::<AD, B, 3>(out))
}

/// The libtorch graph of one attention call: the three leaves and the output that hangs on
/// them. Cloning shares the graph (tch's `shallow_clone`).
#[derive(Clone, Debug)]
struct Saved {
    leaves: [TchTensor; 3],
    out: TchTensor,
}

#[derive(Debug)]
struct SdpaBackward;

impl Backward<T, 3> for SdpaBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad_out = grads.consume::<T>(&ops.node);
        let Saved { leaves, out } = ops.state;
        // d/dx Σ(out ⊙ g) = Jᵀg: libtorch's backward of its own kernel with our gradient.
        let root = (&out.tensor * &grad_out.tensor).sum(out.tensor.kind());
        let inputs: Vec<&tch::Tensor> = leaves.iter().map(|l| &l.tensor).collect();
        let d = tch::Tensor::run_backward(&[root], &inputs, false, false);
        for (parent, g) in ops.parents.into_iter().zip(d) {
            if let Some(node) = parent {
                grads.register::<T>(node.id, TchTensor::new(g));
            }
        }
    }
}

fn sdpa_autodiff(q: Tensor<AD, 4>, k: Tensor<AD, 4>, v: Tensor<AD, 4>) -> Tensor<AD, 4> {
    let scale = 1.0 / (q.dims()[3] as f64).sqrt();
    let (qa, ka, va) = (q.into_primitive().tensor(), k.into_primitive().tensor(), v.into_primitive().tensor());
    let sdpa = |q: &tch::Tensor, k: &tch::Tensor, v: &tch::Tensor| {
        tch::Tensor::scaled_dot_product_attention(q, k, v, None::<tch::Tensor>, 0.0, false, scale, false)
    };
    let nodes = [qa.node.clone(), ka.node.clone(), va.node.clone()];
    let out = match SdpaBackward.prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            // The leaves share burn's storage handles, so burn sees those buffers as shared
            // while this node lives and does not write into them in place. burn gets a copy of
            // the output: burn-tch's in-place ops do not always see a shared view (a `[1, 1, 1,
            // D]` output reshaped to tokens was written into, found by the test below), and
            // libtorch's backward needs the saved output unchanged (its version check fails).
            let leaf =
                |p: &TchTensor| TchTensor::from_existing(p.tensor.detach().set_requires_grad(true), p.storage.clone());
            let leaves = [leaf(&qa.primitive), leaf(&ka.primitive), leaf(&va.primitive)];
            let out = TchTensor::new(sdpa(&leaves[0].tensor, &leaves[1].tensor, &leaves[2].tensor));
            let value = TchTensor::new(out.tensor.detach().copy());
            prep.finish(Saved { leaves, out }, value)
        }
        OpsKind::UnTracked(prep) => {
            let _guard = tch::no_grad_guard();
            prep.finish(TchTensor::new(sdpa(&qa.primitive.tensor, &ka.primitive.tensor, &va.primitive.tensor)))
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
        let ([b, h, n, d], dv) = (q.dims(), v.dims()[3]);
        let s = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (d as f64).sqrt());
        softmax(s, 3).matmul(v).swap_dims(1, 2).reshape([b, n, h * dv])
    }

    type Path<'a> = &'a dyn Fn(Tensor<AD, 4>, Tensor<AD, 4>, Tensor<AD, 4>) -> Tensor<AD, 3>;

    /// `path` against the written-out attention on each `(b, h, n, m, d, dv)`: values and the
    /// gradients of q, k, v, with a non-contiguous q (heads split from a token-major buffer, as
    /// the models pass it).
    fn check(path: Path, sizes: &[(usize, usize, usize, usize, usize, usize)]) {
        let dev = Default::default();
        for &(b, h, n, m, d, dv) in sizes {
            let r = |len, w| Tensor::<AD, 4>::random([b, h, len, w], Distribution::Normal(0.0, 1.0), &dev);
            let (q, k, v) = (r(n, d).require_grad(), r(m, d).require_grad(), r(m, dv).require_grad());
            let q2 = q.clone().swap_dims(1, 2).swap_dims(1, 2);
            let w = Tensor::<AD, 3>::random([b, n, h * dv], Distribution::Normal(0.0, 1.0), &dev);
            let got = path(q2, k.clone(), v.clone());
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
    fn the_host_kernels_match_the_written_out_attention_with_gradients() {
        use super::super::host_sdpa::{autodiff_on_host, plain_on_host};
        // At and above host_sdpa's MIN_SCORES (64·64 scores per head); one query longer than the keys.
        let sizes = [(2, 3, 70, 70, 16, 16), (1, 2, 130, 40, 8, 12), (1, 1, 64, 64, 4, 4)];
        check(&|q, k, v| autodiff_on_host(q, k, v).expect("f32 on the CPU"), &sizes);
        // Without autodiff, the same values.
        let dev = Default::default();
        let r = |len| Tensor::<AD, 4>::random([1, 2, len, 8], Distribution::Normal(0.0, 1.0), &dev);
        let (q, k, v) = (r(70), r(70), r(70));
        let p = |t: &Tensor<AD, 4>| Tensor::<T, 4>::from_data(t.clone().into_data(), &dev);
        let plain = plain_on_host(p(&q), p(&k), p(&v)).expect("f32 on the CPU");
        plain.into_data().assert_approx_eq::<f32>(&reference(q, k, v).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        // Below it libtorch's attention stays.
        let small = Tensor::<AD, 4>::zeros([1, 1, 63, 8], &dev);
        assert!(autodiff_on_host(small.clone(), small.clone(), small).is_err());
    }

    #[test]
    fn libtorch_attention_gradients_match_burn_autodiff_of_the_written_out_attention() {
        let libtorch = |q: Tensor<AD, 4>, k, v: Tensor<AD, 4>| {
            let ([b, h, n, _], dv) = (q.dims(), v.dims()[3]);
            sdpa_autodiff(q, k, v).swap_dims(1, 2).reshape([b, n, h * dv])
        };
        check(&libtorch, &[(2, 3, 70, 70, 16, 16), (1, 2, 130, 9, 8, 12), (1, 1, 1, 1, 4, 4)]);
        // And through the dispatch, whichever path it takes.
        check(&|q, k, v| try_sdpa(q, k, v).expect("a tch path"), &[(2, 3, 70, 70, 16, 16), (1, 2, 5, 9, 8, 12)]);
    }

    #[test]
    fn untracked_inputs_give_the_same_values_and_other_backends_are_handed_back() {
        let dev = Default::default();
        let r = || Tensor::<AD, 4>::random([1, 2, 5, 8], Distribution::Normal(0.0, 1.0), &dev);
        let (q, k, v) = (r(), r(), r());
        let got = try_sdpa(q.clone(), k.clone(), v.clone()).expect("libtorch path");
        got.into_data().assert_approx_eq::<f32>(&reference(q, k, v).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        // Plain LibTorch: the host kernels when the gemm crate runs the linears, else handed
        // back (the model then runs libtorch's attention); another backend: handed back.
        let plain = Tensor::<T, 4>::zeros([1, 1, 64, 4], &dev);
        match try_sdpa(plain.clone(), plain.clone(), plain) {
            Ok(o) => assert!(super::super::linear::gemm_choice().crate_gemm && o.dims() == [1, 64, 4]),
            Err(_) => assert!(!super::super::linear::gemm_choice().crate_gemm),
        }
        let small = Tensor::<T, 4>::zeros([1, 1, 2, 4], &dev);
        assert!(try_sdpa(small.clone(), small.clone(), small).is_err(), "below host_sdpa's MIN_SCORES");
        let fdev = Default::default();
        let flex = Tensor::<burn::backend::Flex, 4>::zeros([1, 1, 2, 4], &fdev);
        assert!(try_sdpa(flex.clone(), flex.clone(), flex).is_err());
    }
}
