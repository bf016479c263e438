//! Exact GELU with its own backward for `Autodiff<Flex>`: Flex evaluates `gelu` and
//! `gelu_backward` as single-threaded loops over libm's `erff` (100 ms forward+backward for
//! [2346, 1536] on 2 cores); here both run on all cores with a rational erf (`erf_f32`, within
//! 4.5e-7 of libm's, see the test).
//! `d/dx gelu(x) = Φ(x) + x·φ(x)`.

use super::buf::{HostView, host_f32, par_chunks};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorData, TensorPrimitive};
use std::any::Any;
use std::sync::Arc;

type AD = Autodiff<Flex>;

/// `Some(gelu(x))` when `B` is `Autodiff<Flex>` and `x` is f32; otherwise `x` comes back.
pub fn try_gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Result<Tensor<B, D>, Tensor<B, D>> {
    if x.dtype() != DType::F32 {
        return Err(x);
    }
    match (Box::new(x) as Box<dyn Any>).downcast::<Tensor<AD, D>>() {
        Ok(x) => {
            Ok(*(Box::new(gelu_autodiff(*x)) as Box<dyn Any>).downcast::<Tensor<B, D>>().expect("B is Autodiff<Flex>"))
        }
        Err(x) => Err(*x.downcast::<Tensor<B, D>>().expect("same type")),
    }
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    type State = (Arc<HostView>, Vec<usize>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [parent] = ops.parents;
        let Some(node) = parent else { return };
        let (x, shape) = ops.state;
        let g = Tensor::<Flex, 1>::from_primitive(TensorPrimitive::Float(grad)).reshape([x.len()]);
        let mut g = host_f32(g);
        let len = per_task(g.len());
        par_chunks(&mut g, len, |i, c| gelu_grad_slice(&x[i * len..][..c.len()], c));
        let t = <Flex as burn::tensor::ops::FloatTensorOps<Flex>>::float_from_data(
            TensorData::new(g, shape),
            &Default::default(),
        );
        grads.register::<Flex>(node.id, t);
    }
}

fn gelu_autodiff<const D: usize>(x: Tensor<AD, D>) -> Tensor<AD, D> {
    let dims = x.dims();
    let xa = x.into_primitive().tensor();
    let xs = HostView::of::<D>(&xa.primitive);
    let mut y = xs.to_vec();
    let len = per_task(y.len());
    par_chunks(&mut y, len, |_, c| gelu_slice(c));
    let out = super::buf::flex_tensor(y, dims);
    let out = match GeluBackward
        .prepare::<burn::backend::autodiff::checkpoint::strategy::NoCheckpointing>([xa.node.clone()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish((Arc::new(xs), dims.to_vec()), out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

/// GELU on host buffers (Flex without autodiff, f32; checked by the dispatch in `super`).
pub(crate) fn host_gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let (dims, dev) = (x.dims(), x.device());
    let mut v = host_f32(x);
    let len = per_task(v.len());
    par_chunks(&mut v, len, |_, c| gelu_slice(c));
    Tensor::from_data(TensorData::new(v, dims), (&dev, burn::tensor::DType::F32))
}

/// Elements per task: an even share of the cores, at least 4096.
fn per_task(n: usize) -> usize {
    n.div_ceil(rayon::current_num_threads().clamp(1, 16)).max(4096)
}

/// `v[i] = gelu(v[i])`, compiled for AVX2 + FMA where the CPU has them (the crate's baseline is
/// SSE2: four lanes), baseline otherwise.
pub(crate) fn gelu_slice(v: &mut [f32]) {
    #[inline(always)]
    fn go(v: &mut [f32]) {
        v.iter_mut().for_each(|e| *e = gelu_f32(*e));
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(v: &mut [f32]) {
            go(v)
        }
        // SAFETY: the features were detected at run time.
        return unsafe { avx2(v) };
    }
    go(v)
}

/// `g[i] *= gelu'(x[i]) = Φ(x) + x·φ(x)`, dispatched as `gelu_slice`; φ's exponential is
/// `exp_f32` (its argument is ≤ 0), which vectorises where libm's `expf` is a call per element.
fn gelu_grad_slice(x: &[f32], g: &mut [f32]) {
    #[inline(always)]
    fn go(x: &[f32], g: &mut [f32]) {
        const INV_SQRT_2PI: f32 = 0.398_942_3;
        for (gi, &xi) in g.iter_mut().zip(x) {
            let cdf = 0.5 * (1.0 + erf_f32(xi * std::f32::consts::FRAC_1_SQRT_2));
            *gi *= cdf + xi * INV_SQRT_2PI * super::attention::exp_f32(-0.5 * xi * xi);
        }
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(x: &[f32], g: &mut [f32]) {
            go(x, g)
        }
        // SAFETY: the features were detected at run time.
        return unsafe { avx2(x, g) };
    }
    go(x, g)
}

/// GELU with erf from a rational approximation x·P(x²)/Q(x²) on [-4, 4] (erf is ±1 to f32
/// precision outside); written so the compiler vectorises it.
#[inline]
pub fn gelu_f32(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_f32(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline]
pub fn erf_f32(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10_f32;
    p = p * x2 + 2.770_681_4e-8;
    p = p * x2 - 2.101_024e-6;
    p = p * x2 - 5.692_506_4e-5;
    p = p * x2 - 7.349_906_3e-4;
    p = p * x2 - 2.954_6e-3;
    p = p * x2 - 1.609_603_3e-2;
    let mut q = -1.456_607_2e-5_f32;
    q = q * x2 - 2.133_740_6e-4;
    q = q * x2 - 1.682_827e-3;
    q = q * x2 - 7.373_329_2e-3;
    q = q * x2 - 1.426_474e-2;
    x * p / q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_libm_to_f32_precision() {
        let mut worst = 0f64;
        for i in -800_000..=800_000 {
            let x = i as f32 * 1e-5;
            let e = (erf_f32(x) as f64 - libm::erf(x as f64)).abs();
            worst = worst.max(e);
        }
        // 4.5e-7 measured: a few f32 ulps of 1.0 (the same rational in f64 is within 6.5e-8).
        assert!(worst < 6e-7, "max |erf − libm| = {worst:e}");
    }

    use burn::tensor::activation::gelu;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn value_and_gradient_match_burn() {
        let dev = Default::default();
        let x = Tensor::<AD, 3>::random([2, 7, 300], Distribution::Normal(0.0, 3.0), &dev).require_grad();
        let w = Tensor::<AD, 3>::random([2, 7, 300], Distribution::Normal(0.0, 1.0), &dev);
        let got = try_gelu(x.clone()).expect("Autodiff<Flex> takes the host path");
        let want = gelu(x.clone());
        // |error| ≤ 0.5·|x|·6e-7 (the erf bound above): 5e-6 covers |x| ≤ 16 (5σ here).
        got.clone().into_data().assert_approx_eq::<f32>(&want.clone().into_data(), Tolerance::rel_abs(1e-5, 5e-6));
        let (g1, g2) = ((got * w.clone()).sum().backward(), (want * w).sum().backward());
        x.grad(&g1)
            .unwrap()
            .into_data()
            .assert_approx_eq::<f32>(&x.grad(&g2).unwrap().into_data(), Tolerance::rel_abs(1e-5, 1e-6));
        assert!(try_gelu(Tensor::<Flex, 1>::zeros([3], &dev)).is_err());
    }
}
