//! A computation written in libtorch ops, run as one op on `LibTorch` and as one node of burn's
//! graph on `Autodiff<LibTorch>`.
//!
//! Under autodiff the closure runs on detached leaf aliases of its inputs (those burn tracks
//! require grad), so libtorch's autograd records the small graph from those leaves to the
//! output. The node keeps that graph; its backward runs libtorch's engine on it from the root
//! `⟨out, g⟩` (a dot product with burn's incoming gradient `g`, whose gradient with respect to
//! `out` is `g` itself), which yields `Jᵀg` for every tracked input with PyTorch's own
//! derivative formulas, one C++ call for the whole chain.
//!
//! burn's value of the output is a detached alias that shares the saved output's storage handle:
//! burn-tch writes in place only into buffers whose handle it holds alone, and libtorch's
//! backward checks that what it saved is unchanged.

use super::{AD, T, Tch, cast, which};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;

/// The closure type: input tensors (in the order they were added) → output.
pub(crate) type Body<'a> = &'a dyn Fn(&[tch::Tensor]) -> tch::Tensor;

/// The inputs of one libtorch computation on a tch backend.
pub(crate) struct Graph<B: Backend> {
    kind: Tch,
    inputs: Vec<FloatTensor<B>>,
}

impl<B: Backend> Graph<B> {
    /// `None` unless `B` is `LibTorch` or `Autodiff<LibTorch>`.
    pub fn new() -> Option<Self> {
        which::<B>().map(|kind| Self { kind, inputs: Vec::new() })
    }

    /// Adds an input; the body sees it at the next index.
    pub fn input<const D: usize>(mut self, t: Tensor<B, D>) -> Self {
        self.inputs.push(t.into_primitive().tensor());
        self
    }

    /// Runs `body` on the inputs and returns its output as a tensor of rank `D`.
    pub fn run<const D: usize>(self, body: Body) -> Tensor<B, D> {
        let out: FloatTensor<B> = match self.kind {
            Tch::Plain => {
                let ts: Vec<tch::Tensor> = self
                    .inputs
                    .into_iter()
                    .map(|p| cast::<FloatTensor<B>, TchTensor>(p).expect("B is LibTorch").tensor)
                    .collect();
                let _guard = tch::no_grad_guard();
                cast(TchTensor::new(body(&ts))).expect("B is LibTorch")
            }
            Tch::Autodiff => {
                let ins = self.inputs.into_iter().map(|p| cast::<FloatTensor<B>, FloatTensor<AD>>(p).expect("B is AD"));
                cast(tracked(ins.collect(), body)).expect("B is Autodiff<LibTorch>")
            }
        };
        Tensor::from_primitive(TensorPrimitive::Float(out))
    }
}

fn tracked(ins: Vec<FloatTensor<AD>>, body: Body) -> FloatTensor<AD> {
    macro_rules! arity {
        ($($n:literal)*) => {
            match ins.len() {
                $($n => node::<$n>(ins.try_into().ok().expect("length checked"), body),)*
                n => panic!("a libtorch graph node takes 1 to 6 inputs, not {n}"),
            }
        };
    }
    arity!(1 2 3 4 5 6)
}

/// The recorded sub-graph: one leaf per input (requiring grad where burn tracks the input) and
/// the output hanging on them. Cloning shares the graph (tch's `shallow_clone`).
#[derive(Clone, Debug)]
struct Saved {
    leaves: Vec<TchTensor>,
    out: TchTensor,
}

#[derive(Debug)]
struct GraphBackward;

impl<const N: usize> Backward<T, N> for GraphBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let g = grads.consume::<T>(&ops.node);
        let Saved { leaves, out } = ops.state;
        let want: Vec<usize> =
            (0..N).filter(|&i| ops.parents[i].is_some() && leaves[i].tensor.requires_grad()).collect();
        if want.is_empty() {
            return;
        }
        let g = g.tensor.to_kind(out.tensor.kind());
        let root = out.tensor.reshape([-1]).dot(&g.reshape([-1]));
        let inputs: Vec<&tch::Tensor> = want.iter().map(|&i| &leaves[i].tensor).collect();
        let d = tch::Tensor::run_backward(&[root], &inputs, false, false);
        for (i, d) in want.into_iter().zip(d) {
            // An input the output does not depend on gets no gradient (libtorch leaves it undefined).
            if let (Some(parent), true) = (&ops.parents[i], d.defined()) {
                grads.register::<T>(parent.id, TchTensor::new(d));
            }
        }
    }
}

fn node<const N: usize>(ins: [FloatTensor<AD>; N], body: Body) -> FloatTensor<AD> {
    let nodes = ins.each_ref().map(|t| t.node.clone());
    match GraphBackward.prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let leaves: Vec<TchTensor> = ins
                .iter()
                .map(|t| {
                    let d = t.primitive.tensor.detach();
                    let d = if t.is_tracked() { d.set_requires_grad(true) } else { d };
                    TchTensor::from_existing(d, t.primitive.storage.clone())
                })
                .collect();
            let ts: Vec<tch::Tensor> = leaves.iter().map(|l| l.tensor.shallow_clone()).collect();
            let out = TchTensor::new(body(&ts));
            // burn's value shares the saved output's storage handle, so burn sees the buffer
            // as shared (and writes nothing into it in place) while this node lives.
            let value = TchTensor::from_existing(out.tensor.detach(), out.storage.clone());
            prep.finish(Saved { leaves, out }, value)
        }
        OpsKind::UnTracked(prep) => {
            let _guard = tch::no_grad_guard();
            let ts: Vec<tch::Tensor> = ins.iter().map(|t| t.primitive.tensor.shallow_clone()).collect();
            prep.finish(TchTensor::new(body(&ts)))
        }
    }
}
