//! The same maths as `burn::nn::Linear::forward`, exact GELU and LayerScale, arranged so that
//! CPU backends take their fast paths (measured on Flex, 2 cores, [3, 782, 1152] tensors):
//!
//! - a bias broadcast over a rank-3 tensor is 8× slower than over a rank-2 one (28 vs 3.6 ms),
//!   so linear layers and per-channel scales run on `[tokens, channels]` views;
//! - Flex's GELU is a single-threaded loop over libm's `erff` (54 ms for [2346, 1536]); on
//!   backends without autodiff whose tensors live in host memory we evaluate it on all cores
//!   with a rational erf (within 4.5e-7 of libm's erf, see the test) and hand the buffer back.
//!   Under `Autodiff<Flex>` a node with a host backward does the same (`host_gelu.rs`); other
//!   autodiff backends run their own `gelu`.

use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::gelu as burn_gelu;

/// `x @ W + b` over the last axis, computed on a 2-D view.
pub fn linear<B: Backend, const D: usize>(l: &Linear<B>, x: Tensor<B, D>) -> Tensor<B, D> {
    let dims = x.dims();
    let c_in = dims[D - 1];
    let rows = dims[..D - 1].iter().product::<usize>();
    let w = l.weight.val();
    let c_out = w.dims()[1];
    let mut y = x.reshape([rows, c_in]).matmul(w);
    if let Some(b) = &l.bias {
        y = y + b.val().reshape([1, c_out]);
    }
    let mut out = dims;
    out[D - 1] = c_out;
    y.reshape(out)
}

/// LayerNorm over the last axis, on a 2-D view (its affine broadcast is then rank 2).
pub fn layer_norm<B: Backend, const D: usize>(ln: &LayerNorm<B>, x: Tensor<B, D>) -> Tensor<B, D> {
    let dims = x.dims();
    let c = dims[D - 1];
    ln.forward(x.reshape([dims.iter().product::<usize>() / c, c])).reshape(dims)
}

/// `x * gamma` with `gamma` over the last axis, on a 2-D view.
pub fn scale_last<B: Backend, const D: usize>(x: Tensor<B, D>, gamma: Tensor<B, 1>) -> Tensor<B, D> {
    let dims = x.dims();
    let c = dims[D - 1];
    (x.reshape([dims.iter().product::<usize>() / c, c]) * gamma.reshape([1, c])).reshape(dims)
}

/// Exact (erf) GELU, as PyTorch's `nn.GELU()` default.
pub fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let x = match super::host_gelu::try_gelu(x) {
        Ok(y) => return y,
        Err(x) => x,
    };
    if B::ad_enabled(&x.device()) || x.dtype() != burn::tensor::DType::F32 || !host_backend::<B>() {
        return burn_gelu(x);
    }
    let dims = x.dims();
    let dev = x.device();
    let mut v = x.into_data().into_vec::<f32>().expect("checked: f32");
    super::host_gelu::par_map(&mut v, |_, e| gelu_f32(e));
    Tensor::from_data(TensorData::new(v, dims), &dev)
}

/// Backends whose tensors are host memory, where a round trip through `TensorData` is a move.
pub fn host_backend<B: Backend>() -> bool {
    let n = std::any::type_name::<B>();
    n.ends_with("::Flex") || n.contains("NdArray")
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
    p = p * x2 - 2.954_600_0e-3;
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
    use burn::backend::{Autodiff, Flex};
    use burn::nn::LinearConfig;
    use burn::tensor::{Distribution, Tolerance};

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

    #[test]
    fn fast_paths_equal_burn_ops() {
        let dev = Default::default();
        let l: Linear<Flex> = LinearConfig::new(24, 40).init(&dev);
        let x = Tensor::<Flex, 4>::random([2, 3, 5, 24], Distribution::Normal(0.0, 2.0), &dev);
        linear(&l, x.clone()).into_data().assert_approx_eq::<f32>(&l.forward(x.clone()).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        let g = Tensor::<Flex, 1>::random([24], Distribution::Normal(0.0, 1.0), &dev);
        scale_last(x.clone(), g.clone()).into_data().assert_approx_eq::<f32>(&(x.clone() * g.reshape([1, 1, 1, 24])).into_data(), Tolerance::rel_abs(1e-6, 1e-6));
        let ln: LayerNorm<Flex> = burn::nn::LayerNormConfig::new(24).init(&dev);
        layer_norm(&ln, x.clone()).into_data().assert_approx_eq::<f32>(&ln.forward(x.clone()).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        gelu(x.clone()).into_data().assert_approx_eq::<f32>(&burn_gelu(x.clone()).into_data(), Tolerance::rel_abs(1e-6, 1e-6));
        assert!(host_backend::<Flex>() && !host_backend::<Autodiff<Flex>>());
        // Under autodiff the result still has a gradient.
        let xa = Tensor::<Autodiff<Flex>, 2>::from_data(x.reshape([30, 24]).into_data(), &dev).require_grad();
        let gr = gelu(xa.clone()).sum().backward();
        assert!(xa.grad(&gr).is_some());
    }
}
