//! One-input libtorch ops whose backward is a single libtorch kernel, called directly: one op on
//! `LibTorch`, one node on `Autodiff<LibTorch>`.
//!
//! `graph::Graph` would run libtorch's autograd engine from the root `⟨out, g⟩`: for these ops
//! that root's product and its backward are two more passes over the output than the backward
//! kernel itself, plus the engine's set-up, per call. burn's own ReLU backward on tch is a
//! comparison and a `masked_fill` (two kernels and a bool tensor; PyTorch's is one
//! `threshold_backward`).

use super::{AD, T, Tch, cast, which};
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
            Unary::Bilinear { out, align_corners } => x.upsample_bilinear2d(out, *align_corners, None, None),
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
            Unary::Bilinear { out, align_corners } => {
                tch::Tensor::upsample_bilinear2d_backward(g, out, saved.in_size.as_slice(), *align_corners, None, None)
            }
        }
    }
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
