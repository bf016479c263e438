//! One autodiff graph for a model's parameters before its forward (training steps only).
//!
//! burn 0.21's autodiff gives each tracked leaf — every parameter, after each optimizer step —
//! a graph of its own, and merges two graphs when an op's parents lie in both. The merge keeps
//! whichever graph its `HashMap` yields first and moves every node key of the other into it, so
//! a parameter first used late in the forward (a DPT head's convolution) re-keys the whole
//! activation graph half the time: 6–13 % of a small tch step in a profile, and a spread between
//! processes of the same binary (docs/benchmarks.md, "burn's graph merges"). Joining the
//! parameters first, while every graph holds one node, costs one slice per parameter and one
//! concatenation per rank; the forward then meets no other graph.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

struct Corners<B: Backend> {
    firsts: Vec<Tensor<B, 1>>,
}

impl<B: Backend> ModuleVisitor<B> for Corners<B> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        let t = param.val();
        if t.is_require_grad() && t.shape().num_elements() > 0 {
            let corner: [std::ops::Range<usize>; D] = std::array::from_fn(|_| 0..1);
            self.firsts.push(t.slice(corner).reshape([1]));
        }
    }
}

/// A one-element-per-parameter tensor whose node has every tracked parameter of `model` for an
/// ancestor; keep it until the step's backward. `None` when nothing is tracked.
pub fn join_parameters<B: AutodiffBackend, M: Module<B>>(model: &M) -> Option<Tensor<B, 1>> {
    let mut c = Corners { firsts: Vec::new() };
    model.visit(&mut c);
    (!c.firsts.is_empty()).then(|| Tensor::cat(c.firsts, 0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Distribution;
    use models::backend::Train;

    #[derive(Module, Debug)]
    struct Two<B: Backend> {
        a: Linear<B>,
        b: Linear<B>,
    }

    #[test]
    fn joining_covers_every_tracked_parameter_and_leaves_the_gradients_unchanged() {
        let dev = Default::default();
        let m = Two { a: LinearConfig::new(4, 3).init::<Train>(&dev), b: LinearConfig::new(3, 2).init(&dev) };
        let x = Tensor::<Train, 2>::random([5, 4], Distribution::Normal(0.0, 1.0), &dev);
        let grads = |join: bool| {
            let joined = if join { join_parameters(&m) } else { None };
            // Two weights and two biases, one element each.
            assert_eq!(joined.as_ref().map(|t| t.dims()), join.then_some([4]));
            let g = m.b.forward(m.a.forward(x.clone())).powi_scalar(2).sum().backward();
            let w = |p: &Tensor<Train, 2>| p.grad(&g).expect("weight gradient").into_data();
            let b = |p: &Tensor<Train, 1>| p.grad(&g).expect("bias gradient").into_data();
            let bias = |l: &Linear<Train>| l.bias.as_ref().expect("bias").val();
            (w(&m.a.weight.val()), w(&m.b.weight.val()), b(&bias(&m.a)), b(&bias(&m.b)))
        };
        let (plain, joined) = (grads(false), grads(true));
        assert_eq!(plain, joined);
        assert!(join_parameters(&m.clone().no_grad()).is_none(), "nothing tracked, nothing joined");
    }
}
