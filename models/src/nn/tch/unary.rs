//! One-input libtorch ops whose backward is a single libtorch kernel, called directly: one op on
//! `LibTorch`, one node on `Autodiff<LibTorch>`.
//!
//! `graph::Graph` would run libtorch's autograd engine from the root `⟨out, g⟩`: for these ops
//! that root's product and its backward are two more passes over the output than the backward
//! kernel itself, plus the engine's set-up, per call. burn's own ReLU backward on tch is a
//! comparison and a `masked_fill` (two kernels and a bool tensor; PyTorch's is one
//! `threshold_backward`).
//!
//! The bilinear resize of f32 CPU tensors runs on the host kernels Flex uses
//! (`nn::host::bilinear_kernel`), forward and backward: libtorch's CPU
//! `upsample_bilinear2d_backward` scatters each output's gradient with four indexed adds
//! (torch 2.9, 2 threads: [3, 8, 96, 128] → 168×224 took 3.0 ms, 1.2 ms forward), ~20 % of the
//! tiny recon step's backward in its profile. Other devices and dtypes keep libtorch's kernels.

use super::host_sdpa::elems;
use super::{AD, T, Tch, cast, host_tensor, which};
use crate::nn::host::bilinear_kernel::{Plan, resize_into, resize_t_into};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;

/// The op and what its backward needs besides the incoming gradient.
#[derive(Clone, Debug)]
pub(crate) enum Unary {
    /// `max(x, 0)`; the backward reads the output.
    Relu,
    /// `upsample_bilinear2d` of `[N, C, H, W]` to `out` (PyTorch's `F.interpolate` bilinear).
    Bilinear { out: [i64; 2], align_corners: bool },
}

impl Unary {
    fn forward(&self, x: &tch::Tensor) -> tch::Tensor {
        match self {
            Unary::Relu => x.relu(),
            Unary::Bilinear { out, align_corners } => match host_plan(&x.size(), *out, *align_corners, x) {
                Some(p) => {
                    let x = x.contiguous();
                    host_tensor(&[x.size()[0], x.size()[1], out[0], out[1]], |o| resize_into(elems(&x), &p, o))
                }
                None => x.upsample_bilinear2d(out, *align_corners, None, None),
            },
        }
    }

    /// Whether the backward reads the forward's output (then the node keeps it).
    fn keeps_output(&self) -> bool {
        matches!(self, Unary::Relu)
    }

    fn backward(&self, g: &tch::Tensor, saved: &Saved) -> tch::Tensor {
        match self {
            Unary::Relu => {
                let out = &saved.out.as_ref().expect("relu keeps its output").tensor;
                out.threshold_backward(g, 0.0)
            }
            Unary::Bilinear { out, align_corners } => match host_plan(&saved.in_size, *out, *align_corners, g) {
                Some(p) => {
                    let g = g.contiguous();
                    host_tensor(&saved.in_size, |dx| resize_t_into(elems(&g), &p, dx))
                }
                None => tch::Tensor::upsample_bilinear2d_backward(
                    g,
                    out,
                    saved.in_size.as_slice(),
                    *align_corners,
                    None,
                    None,
                ),
            },
        }
    }
}

/// The host kernels' plan for resizing `[N, C, H, W]` (`in_size`) to `out`, when `t` (the input
/// or the gradient) is a non-empty f32 CPU tensor.
fn host_plan(in_size: &[i64], out: [i64; 2], align_corners: bool, t: &tch::Tensor) -> Option<Plan> {
    let on_host = t.kind() == tch::Kind::Float && t.device() == tch::Device::Cpu && t.numel() > 0;
    let &[n, c, h, w] = in_size else { return None };
    (on_host && h > 0 && w > 0)
        .then(|| Plan::new([n, c, h, w].map(|v| v as usize), out[0] as usize, out[1] as usize, align_corners))
}

/// `op(x)` and its input gradient for `g`, without burn (for tests against libtorch's kernels).
#[cfg(test)]
pub(crate) fn forward_and_backward(op: &Unary, x: &tch::Tensor, g: &tch::Tensor) -> (tch::Tensor, tch::Tensor) {
    let y = op.forward(x);
    let saved =
        Saved { op: op.clone(), in_size: x.size(), out: op.keeps_output().then(|| TchTensor::new(y.shallow_clone())) };
    let dx = op.backward(g, &saved);
    (y, dx)
}

/// `op(x)` on the tch backends; `x` comes back on others.
pub(crate) fn unary<B: Backend, const D: usize>(x: Tensor<B, D>, op: Unary) -> Result<Tensor<B, D>, Tensor<B, D>> {
    let Some(kind) = which::<B>() else { return Err(x) };
    let x = x.into_primitive().tensor();
    let out: FloatTensor<B> = match kind {
        Tch::Plain => {
            let x = cast::<FloatTensor<B>, TchTensor>(x).expect("B is LibTorch");
            let _guard = tch::no_grad_guard();
            cast(TchTensor::new(op.forward(&x.tensor))).expect("B is LibTorch")
        }
        Tch::Autodiff => {
            let x = cast::<FloatTensor<B>, FloatTensor<AD>>(x).expect("B is AD");
            cast(unary_ad(x, op)).expect("B is Autodiff<LibTorch>")
        }
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}

#[derive(Clone, Debug)]
struct Saved {
    op: Unary,
    in_size: Vec<i64>,
    /// The output, sharing its storage handle with burn's value (burn then writes nothing into
    /// it in place while this node lives).
    out: Option<TchTensor>,
}

#[derive(Debug)]
struct UnaryBackward;

impl Backward<T, 1> for UnaryBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let g = grads.consume::<T>(&ops.node).tensor;
        if let Some(parent) = &ops.parents[0] {
            let _guard = tch::no_grad_guard();
            grads.register::<T>(parent.id, TchTensor::new(ops.state.op.backward(&g, &ops.state)));
        }
    }
}

fn unary_ad(x: FloatTensor<AD>, op: Unary) -> FloatTensor<AD> {
    let _guard = tch::no_grad_guard();
    match UnaryBackward.prepare::<NoCheckpointing>([x.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let out = TchTensor::new(op.forward(&x.primitive.tensor));
            let saved = Saved { in_size: x.primitive.tensor.size(), out: op.keeps_output().then(|| out.clone()), op };
            prep.finish(saved, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(TchTensor::new(op.forward(&x.primitive.tensor))),
    }
}
