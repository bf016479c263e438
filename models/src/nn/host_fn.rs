//! A differentiable function evaluated on host `f32` buffers: one op on the CPU backends (Flex,
//! and LibTorch on its CPU device), one node of burn's graph with the function's own backward
//! under their autodiff.
//!
//! For computations that burn's autodiff would otherwise write out as dozens of small ops,
//! each a graph node with its own backward (the recon losses' masked finite differences: on
//! tch ~30 libtorch calls per scale and term, most of the loss phase). The inputs and the output
//! are rank-1 views (the function keeps the shapes it needs) and cross to the host by one copy
//! each; a backend the dispatch does not know (wgpu, CUDA) gets its inputs back and runs the
//! composition of burn ops instead.

#[cfg(any(feature = "flex", feature = "tch"))]
use burn::backend::autodiff::{
    checkpoint::{base::Checkpointer, strategy::NoCheckpointing},
    grads::Gradients,
    ops::{Backward, Ops, OpsKind},
};
use burn::prelude::*;
use burn::tensor::DType;
#[cfg(any(feature = "flex", feature = "tch"))]
use burn::tensor::{TensorData, TensorPrimitive, ops::FloatTensor};
#[cfg(any(feature = "flex", feature = "tch"))]
use std::{any::Any, sync::Arc};

/// A function of `N` rank-1 `f32` inputs to one rank-1 output, with its vector-Jacobian product.
pub trait HostFn: Send + Sync + std::fmt::Debug + 'static {
    /// What the forward keeps for the backward.
    type Saved: Clone + Send + std::fmt::Debug + 'static;

    /// The output and what the backward needs.
    fn forward(&self, inputs: &[&[f32]]) -> (Vec<f32>, Self::Saved);

    /// `grad` (d loss / d output) → d loss / d input `i` for every `i` with `need[i]` (length
    /// of input `i`); `None` elsewhere, or for an input the output does not depend on (it gets
    /// zeros: burn needs a gradient for every tracked input of a node).
    fn backward(&self, saved: &Self::Saved, grad: &[f32], need: &[bool]) -> Vec<Option<Vec<f32>>>;
}

/// `f(inputs)` as one op (no autodiff) or one graph node (autodiff) on Flex and on LibTorch's
/// CPU device, for f32 inputs; the inputs come back otherwise.
pub fn host_fn<B: Backend, F: HostFn, const N: usize>(
    f: F,
    inputs: [Tensor<B, 1>; N],
) -> Result<Tensor<B, 1>, [Tensor<B, 1>; N]> {
    if N == 0 || inputs.iter().any(|t| t.dtype() != DType::F32) {
        return Err(inputs);
    }
    dispatch(f, inputs)
}

#[cfg(not(any(feature = "flex", feature = "tch")))]
fn dispatch<B: Backend, F: HostFn, const N: usize>(
    _: F,
    inputs: [Tensor<B, 1>; N],
) -> Result<Tensor<B, 1>, [Tensor<B, 1>; N]> {
    Err(inputs)
}

/// The backends this build has host paths for, in turn.
#[cfg(any(feature = "flex", feature = "tch"))]
fn dispatch<B: Backend, F: HostFn, const N: usize>(
    f: F,
    inputs: [Tensor<B, 1>; N],
) -> Result<Tensor<B, 1>, [Tensor<B, 1>; N]> {
    let f = Arc::new(f);
    let r = Err(inputs);
    #[cfg(feature = "flex")]
    let r = {
        use burn::backend::{Autodiff, Flex};
        r.or_else(|i| try_on::<B, Flex, F, N>(&f, i, plain::<Flex, F, N>))
            .or_else(|i| try_on::<B, Autodiff<Flex>, F, N>(&f, i, tracked::<Flex, F, N>))
    };
    #[cfg(feature = "tch")]
    let r = {
        use burn::backend::libtorch::LibTorchDevice;
        use burn::backend::{Autodiff, LibTorch};
        r.or_else(|i| match cast::<_, LibTorchDevice>(i[0].device()) {
            Ok(LibTorchDevice::Cpu) => try_on::<B, LibTorch, F, N>(&f, i, plain::<LibTorch, F, N>)
                .or_else(|i| try_on::<B, Autodiff<LibTorch>, F, N>(&f, i, tracked::<LibTorch, F, N>)),
            _ => Err(i),
        })
    };
    r
}

/// `run`'s output when `B` is `X`; else the inputs back.
#[cfg(any(feature = "flex", feature = "tch"))]
fn try_on<B: Backend, X: Backend, F: HostFn, const N: usize>(
    f: &Arc<F>,
    inputs: [Tensor<B, 1>; N],
    run: fn(&Arc<F>, [FloatTensor<X>; N]) -> FloatTensor<X>,
) -> Result<Tensor<B, 1>, [Tensor<B, 1>; N]> {
    let xs = cast::<_, [Tensor<X, 1>; N]>(inputs)?;
    let out = run(f, xs.map(|t| t.into_primitive().tensor()));
    let out = Tensor::<X, 1>::from_primitive(TensorPrimitive::Float(out));
    Ok(cast::<_, Tensor<B, 1>>(out).unwrap_or_else(|_| unreachable!("X is B")))
}

/// A value of type `Y` when `x` is one (a safe `Any` downcast); otherwise `x` back.
#[cfg(any(feature = "flex", feature = "tch"))]
fn cast<X: 'static, Y: 'static>(x: X) -> Result<Y, X> {
    match (Box::new(x) as Box<dyn Any>).downcast::<Y>() {
        Ok(y) => Ok(*y),
        Err(x) => Err(*x.downcast::<X>().expect("the value just boxed")),
    }
}

#[cfg(any(feature = "flex", feature = "tch"))]
fn to_host<X: Backend>(p: FloatTensor<X>) -> Vec<f32> {
    Tensor::<X, 1>::from_primitive(TensorPrimitive::Float(p))
        .into_data()
        .into_vec::<f32>()
        .expect("f32 (checked by the dispatch)")
}

#[cfg(any(feature = "flex", feature = "tch"))]
fn from_host<X: Backend>(v: Vec<f32>, device: &X::Device) -> FloatTensor<X> {
    let n = v.len();
    Tensor::<X, 1>::from_data(TensorData::new(v, [n]), (device, DType::F32)).into_primitive().tensor()
}

#[cfg(any(feature = "flex", feature = "tch"))]
fn plain<X: Backend, F: HostFn, const N: usize>(f: &Arc<F>, xs: [FloatTensor<X>; N]) -> FloatTensor<X> {
    let device = X::float_device(&xs[0]);
    let host: Vec<Vec<f32>> = xs.into_iter().map(to_host::<X>).collect();
    let refs: Vec<&[f32]> = host.iter().map(|v| v.as_slice()).collect();
    from_host::<X>(f.forward(&refs).0, &device)
}

#[cfg(any(feature = "flex", feature = "tch"))]
#[derive(Debug)]
struct HostFnBackward<F>(std::marker::PhantomData<F>);

/// The function, what it saved, the inputs' device and lengths.
#[cfg(any(feature = "flex", feature = "tch"))]
type State<F, D, const N: usize> = (Arc<F>, <F as HostFn>::Saved, D, [usize; N]);

#[cfg(any(feature = "flex", feature = "tch"))]
impl<X: Backend, F: HostFn, const N: usize> Backward<X, N> for HostFnBackward<F> {
    type State = State<F, X::Device, N>;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = to_host::<X>(grads.consume::<X>(&ops.node));
        let (f, saved, device, lens) = ops.state;
        let need = ops.parents.each_ref().map(|p| p.is_some());
        let d = f.backward(&saved, &grad, &need);
        for ((parent, d), len) in ops.parents.into_iter().zip(d).zip(lens) {
            if let Some(parent) = parent {
                grads.register::<X>(parent.id, from_host::<X>(d.unwrap_or_else(|| vec![0.0; len]), &device));
            }
        }
    }
}

#[cfg(any(feature = "flex", feature = "tch"))]
fn tracked<X: Backend, F: HostFn, const N: usize>(
    f: &Arc<F>,
    xs: [FloatTensor<burn::backend::Autodiff<X>>; N],
) -> FloatTensor<burn::backend::Autodiff<X>> {
    let nodes = xs.each_ref().map(|t| t.node.clone());
    let device = X::float_device(&xs[0].primitive);
    let host: Vec<Vec<f32>> = xs.into_iter().map(|t| to_host::<X>(t.primitive)).collect();
    let lens = std::array::from_fn(|i| host[i].len());
    let refs: Vec<&[f32]> = host.iter().map(|v| v.as_slice()).collect();
    let (out, saved) = f.forward(&refs);
    let out = from_host::<X>(out, &device);
    match HostFnBackward::<F>(Default::default()).prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish((f.clone(), saved, device, lens), out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    }
}

#[cfg(all(test, any(feature = "flex", feature = "tch")))]
mod tests {
    use super::*;
    use burn::backend::Autodiff;
    use burn::tensor::backend::AutodiffBackend;
    use burn::tensor::{Distribution, Tolerance};

    /// `[Σ w·x², Σ x]` with its gradient.
    #[derive(Debug)]
    struct Quad;

    impl HostFn for Quad {
        type Saved = (Vec<f32>, Vec<f32>);

        fn forward(&self, i: &[&[f32]]) -> (Vec<f32>, Self::Saved) {
            let (x, w) = (i[0], i[1]);
            let q = x.iter().zip(w).map(|(x, w)| w * x * x).sum::<f32>();
            (vec![q, x.iter().sum()], (x.to_vec(), w.to_vec()))
        }

        fn backward(&self, (x, w): &Self::Saved, g: &[f32], need: &[bool]) -> Vec<Option<Vec<f32>>> {
            let dx = x.iter().zip(w).map(|(x, w)| g[0] * 2.0 * w * x + g[1]).collect();
            let dw = x.iter().map(|x| g[0] * x * x).collect();
            vec![need[0].then_some(dx), need[1].then_some(dw)]
        }
    }

    /// Values and both gradients against burn's composition under autodiff `AD` (an untracked
    /// input gets none), the plain backend's value, and a bf16 input handed back.
    fn node_matches_the_composition<AD: AutodiffBackend>() {
        let dev = Default::default();
        let r = || Tensor::<AD::InnerBackend, 1>::random([37], Distribution::Normal(0.0, 1.0), &dev).into_data();
        let (x0, w0, u) = (r(), r(), Tensor::<AD, 1>::from_data(r(), &dev));
        for track_w in [true, false] {
            let run = |host: bool| {
                let x = Tensor::<AD, 1>::from_data(x0.clone(), &dev).require_grad();
                let w = Tensor::<AD, 1>::from_data(w0.clone(), &dev);
                let w = if track_w { w.require_grad() } else { w };
                let y = if host {
                    host_fn(Quad, [x.clone(), w.clone()]).expect("a host backend under autodiff")
                } else {
                    Tensor::cat(vec![(w.clone() * x.clone().powi_scalar(2)).sum(), x.clone().sum()], 0)
                };
                let g = (y.clone() * u.clone().narrow(0, 0, 2)).sum().backward();
                (y.into_data(), x.grad(&g).expect("dx").into_data(), w.grad(&g).map(|d| d.into_data()))
            };
            let ((y, dx, dw), (ye, dxe, dwe)) = (run(true), run(false));
            let tol = Tolerance::rel_abs(1e-5, 1e-5);
            y.assert_approx_eq::<f32>(&ye, tol);
            dx.assert_approx_eq::<f32>(&dxe, tol);
            assert_eq!(dw.is_some(), track_w);
            if let (Some(dw), Some(dwe)) = (dw, dwe) {
                dw.assert_approx_eq::<f32>(&dwe, tol);
            }
        }
        let x = Tensor::<AD::InnerBackend, 1>::from_data(x0.clone(), &dev);
        let w = Tensor::<AD::InnerBackend, 1>::from_data(w0, &dev);
        let y = host_fn(Quad, [x.clone(), w.clone()]).expect("a host backend");
        let q = (w * x.clone().powi_scalar(2)).sum().into_scalar().elem::<f32>();
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::from([q, x.clone().sum().into_scalar().elem::<f32>()]),
            Tolerance::rel_abs(1e-5, 1e-5),
        );
        let xb = x.cast(DType::BF16);
        assert!(host_fn(Quad, [xb.clone(), xb]).is_err());
    }

    #[cfg(feature = "flex")]
    #[test]
    fn node_matches_the_composition_on_flex() {
        node_matches_the_composition::<Autodiff<burn::backend::Flex>>();
    }

    #[cfg(feature = "tch")]
    #[test]
    fn node_matches_the_composition_on_tch() {
        node_matches_the_composition::<Autodiff<burn::backend::LibTorch>>();
    }
}
