//! One autodiff graph for a model's parameters before its forward (training steps only).
//!
//! burn 0.21's autodiff gives each tracked leaf — every parameter, after each optimizer step —
//! a graph of its own, and merges two graphs when an op's parents lie in both. The merge keeps
//! whichever graph its `HashMap` yields first and moves every node key of the other into it, so
//! a parameter first used late in the forward (a DPT head's convolution) re-keys the whole
//! activation graph half the time: 6–13 % of a small tch step in a profile, and a spread between
//! processes of the same binary (docs/benchmarks.md, "burn's graph merges"). Joining the
//! parameters first, while every graph holds one node, makes the forward meet no other graph.
//!
//! On the build's training backend (`models::backend::Train`) the join is one no-op node whose
//! parents are every parameter (no tensor op; its value is the first parameter's, shared);
//! elsewhere one corner slice per parameter and one concatenation. It must be one node: a merge
//! re-points the merged graphs' origins at the survivor without listing them among its keys, so
//! a tree of joins leaves the first level's parameters on emptied graphs, and the forward merged
//! them again (tiny tch recon step forward 27–29 → 30–34 ms).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::ops::FloatTensor;
use std::any::Any;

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

/// The joined graphs' handle: keep it until the step's backward.
pub struct Joined {
    /// Tracked parameters joined.
    pub parameters: usize,
    /// Whether by one join node (else by corner slices).
    pub one_node: bool,
    _root: Box<dyn Any>,
}

struct Prims<B: Backend>(Vec<FloatTensor<B>>);

impl<B: Backend> ModuleVisitor<B> for Prims<B> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        let t = param.val();
        if t.is_require_grad() && t.shape().num_elements() > 0 {
            self.0.push(t.into_primitive().tensor());
        }
    }
}

/// A value whose node has every tracked parameter of `model` for a parent (or ancestor); keep
/// it until the step's backward. `None` when nothing is tracked.
pub fn join_parameters<B: AutodiffBackend, M: Module<B>>(model: &M) -> Option<Joined> {
    let mut p = Prims::<B>(Vec::new());
    model.visit(&mut p);
    let parameters = p.0.len();
    if parameters == 0 {
        return None;
    }
    let prims = (Box::new(p.0) as Box<dyn Any>).downcast::<Vec<FloatTensor<models::backend::Train>>>();
    let root: Option<Box<dyn Any>> = prims.ok().and_then(|p| match p.len() {
        0..=64 => Some(Box::new(join::<64>(&p)) as Box<dyn Any>),
        65..=512 => Some(Box::new(join::<512>(&p))),
        513..=4096 => Some(Box::new(join::<4096>(&p))),
        _ => None,
    });
    let one_node = root.is_some();
    let root = root.unwrap_or_else(|| Box::new(corners(model)));
    Some(Joined { parameters, one_node, _root: root })
}

/// The join on any autodiff backend: one corner slice per tracked parameter, concatenated.
fn corners<B: AutodiffBackend, M: Module<B>>(model: &M) -> Tensor<B, 1> {
    let mut c = Corners { firsts: Vec::new() };
    model.visit(&mut c);
    Tensor::cat(c.firsts, 0)
}

/// Nothing flows back through a join: its value is never part of a loss.
#[derive(Debug)]
struct Join;

impl<X: Backend, const N: usize> Backward<X, N> for Join {
    type State = ();

    fn backward(self, _ops: Ops<(), N>, _grads: &mut Gradients, _checkpointer: &mut Checkpointer) {}
}

/// One join node over `prims` (1..=N of them; the slots past them repeat the first).
fn join<const N: usize>(prims: &[FloatTensor<models::backend::Train>]) -> FloatTensor<models::backend::Train> {
    let nodes: [_; N] = std::array::from_fn(|i| prims.get(i).unwrap_or(&prims[0]).node.clone());
    <Join as Backward<models::backend::Inner, N>>::prepare::<NoCheckpointing>(Join, nodes)
        .compute_bound()
        .stateless(prims[0].primitive.clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Distribution;
    use models::backend::Train;

    #[derive(Module, Debug)]
    struct Chain<B: Backend> {
        layers: Vec<Linear<B>>,
    }

    /// The one join node (40 layers, 80 parameters: the 512-parent node) and the corner slices
    /// other backends get leave every gradient as it was.
    #[test]
    fn joining_covers_every_tracked_parameter_and_leaves_the_gradients_unchanged() {
        let dev = Default::default();
        let m =
            Chain::<Train> { layers: (0..40).map(|i| LinearConfig::new(4 + i % 2, 5 - i % 2).init(&dev)).collect() };
        let x = Tensor::<Train, 2>::random([3, 4], Distribution::Normal(0.0, 1.0), &dev);
        let grads = |join: usize| {
            let joined = (join == 1).then(|| join_parameters(&m).expect("tracked parameters"));
            assert!(joined.as_ref().is_none_or(|j| j.parameters == 80 && j.one_node));
            let sliced = (join == 2).then(|| corners(&m));
            assert!(sliced.as_ref().is_none_or(|t| t.dims() == [80]));
            let g = m.layers.iter().fold(x.clone(), |x, l| l.forward(x)).powi_scalar(2).sum().backward();
            let mut all = vec![];
            for l in &m.layers {
                all.push(l.weight.val().grad(&g).expect("weight gradient").into_data());
                all.push(l.bias.as_ref().expect("bias").val().grad(&g).expect("bias gradient").into_data());
            }
            all
        };
        let plain = grads(0);
        assert_eq!(plain, grads(1), "joined by one node");
        assert_eq!(plain, grads(2), "joined by slices");
        assert!(join_parameters(&m.clone().no_grad()).is_none(), "nothing tracked, nothing joined");
    }
}
