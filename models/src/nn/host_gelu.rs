//! Exact GELU with its own backward for `Autodiff<Flex>`: Flex evaluates `gelu` and
//! `gelu_backward` as single-threaded loops over libm's `erff` (100 ms forward+backward for
//! [2346, 1536] on 2 cores); here both run on all cores with the rational erf of `fast.rs`.
//! `d/dx gelu(x) = Φ(x) + x·φ(x)`.

use super::fast::{erf_f32, gelu_f32};
use super::host_attention::host_f32;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorData, TensorPrimitive};
use std::any::Any;
use std::sync::Arc;

type AD = Autodiff<Flex>;

/// Apply `f` to every element, on all cores.
pub fn par_map(v: &mut [f32], f: impl Fn(usize, f32) -> f32 + Sync) {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16);
    let chunk = v.len().div_ceil(threads).max(4096);
    let f = &f;
    std::thread::scope(|s| {
        for (ci, part) in v.chunks_mut(chunk).enumerate() {
            s.spawn(move || part.iter_mut().enumerate().for_each(|(i, e)| *e = f(ci * chunk + i, *e)));
        }
    });
}

/// `Some(gelu(x))` when `B` is `Autodiff<Flex>` and `x` is f32; otherwise `x` comes back.
pub fn try_gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Result<Tensor<B, D>, Tensor<B, D>> {
    if x.dtype() != DType::F32 {
        return Err(x);
    }
    match (Box::new(x) as Box<dyn Any>).downcast::<Tensor<AD, D>>() {
        Ok(x) => Ok(*(Box::new(gelu_autodiff(*x)) as Box<dyn Any>).downcast::<Tensor<B, D>>().expect("B is Autodiff<Flex>")),
        Err(x) => Err(*x.downcast::<Tensor<B, D>>().expect("same type")),
    }
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    type State = (Arc<Vec<f32>>, Vec<usize>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [parent] = ops.parents;
        let Some(node) = parent else { return };
        let (x, shape) = ops.state;
        let g = Tensor::<Flex, 1>::from_primitive(TensorPrimitive::Float(grad)).reshape([x.len()]);
        let mut g = host_f32(g);
        const INV_SQRT_2PI: f32 = 0.398_942_3;
        par_map(&mut g, |i, gi| {
            let xi = x[i];
            let cdf = 0.5 * (1.0 + erf_f32(xi * std::f32::consts::FRAC_1_SQRT_2));
            gi * (cdf + xi * INV_SQRT_2PI * (-0.5 * xi * xi).exp())
        });
        let t = <Flex as burn::tensor::ops::FloatTensorOps<Flex>>::float_from_data(TensorData::new(g, shape), &Default::default());
        grads.register::<Flex>(node.id, t);
    }
}

fn gelu_autodiff<const D: usize>(x: Tensor<AD, D>) -> Tensor<AD, D> {
    let dims = x.dims();
    let xa = x.into_primitive().tensor();
    let xs = host_f32(Tensor::<Flex, D>::from_primitive(TensorPrimitive::Float(xa.primitive.clone())));
    let mut y = xs.clone();
    par_map(&mut y, |_, v| gelu_f32(v));
    let out = Tensor::<Flex, D>::from_data(TensorData::new(y, dims), &Default::default()).into_primitive().tensor();
    let out = match GeluBackward.prepare::<burn::backend::autodiff::checkpoint::strategy::NoCheckpointing>([xa.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish((Arc::new(xs), dims.to_vec()), out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::activation::gelu;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn value_and_gradient_match_burn() {
        let dev = Default::default();
        let x = Tensor::<AD, 3>::random([2, 7, 300], Distribution::Normal(0.0, 3.0), &dev).require_grad();
        let w = Tensor::<AD, 3>::random([2, 7, 300], Distribution::Normal(0.0, 1.0), &dev);
        let got = try_gelu(x.clone()).expect("Autodiff<Flex> takes the host path");
        let want = gelu(x.clone());
        got.clone().into_data().assert_approx_eq::<f32>(&want.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-6));
        let (g1, g2) = ((got * w.clone()).sum().backward(), (want * w).sum().backward());
        x.grad(&g1).unwrap().into_data().assert_approx_eq::<f32>(&x.grad(&g2).unwrap().into_data(), Tolerance::rel_abs(1e-5, 1e-6));
        assert!(try_gelu(Tensor::<Flex, 1>::zeros([3], &dev)).is_err());
    }
}
