//! The same maths as `burn::nn::Linear::forward`, exact GELU and LayerScale, arranged so that
//! CPU backends take their fast paths (measured on Flex, 2 cores, [3, 782, 1152] tensors):
//!
//! - a bias broadcast over a rank-3 tensor is 8× slower than over a rank-2 one (28 vs 3.6 ms),
//!   so linear layers and per-channel scales run on `[tokens, channels]` views, the linear
//!   layers on flex through `host::linear` (flex's matmul copies its every output);
//! - GELU and the supported convolutions go to the host kernels (`super::host`) on Flex and
//!   `Autodiff<Flex>`; every other backend runs burn's own op.

use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::gelu as burn_gelu;

/// `x @ W + b` over the last axis, computed on a 2-D view.
pub fn linear<B: Backend, const D: usize>(l: &Linear<B>, x: Tensor<B, D>) -> Tensor<B, D> {
    let dims = x.dims();
    let c_in = dims[D - 1];
    let rows = dims[..D - 1].iter().product::<usize>();
    let w = l.weight.val();
    let c_out = w.dims()[1];
    let y = match super::host::linear(x.reshape([rows, c_in]), w, l.bias.as_ref().map(|b| b.val())) {
        Ok(y) => y,
        Err((x, w, b)) => {
            let y = x.matmul(w);
            match b {
                Some(b) => y + b.reshape([1, c_out]),
                None => y,
            }
        }
    };
    let mut out = dims;
    out[D - 1] = c_out;
    y.reshape(out)
}

/// LayerNorm over the last axis, on a 2-D view (its affine broadcast is then rank 2); on Flex
/// and `Autodiff<Flex>` the host op. `eps` must be the one `ln` was made with (burn keeps it
/// private): the modules that call this keep it beside the norm.
pub fn layer_norm<B: Backend, const D: usize>(ln: &LayerNorm<B>, eps: f64, x: Tensor<B, D>) -> Tensor<B, D> {
    let dims = x.dims();
    let c = dims[D - 1];
    let x = x.reshape([dims.iter().product::<usize>() / c, c]);
    super::host::layer_norm(x, ln, eps as f32).unwrap_or_else(|x| ln.forward(x)).reshape(dims)
}

/// `x * gamma` with `gamma` over the last axis, on a 2-D view.
pub fn scale_last<B: Backend, const D: usize>(x: Tensor<B, D>, gamma: Tensor<B, 1>) -> Tensor<B, D> {
    let dims = x.dims();
    let c = dims[D - 1];
    (x.reshape([dims.iter().product::<usize>() / c, c]) * gamma.reshape([1, c])).reshape(dims)
}

/// Exact (erf) GELU, as PyTorch's `nn.GELU()` default.
pub fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    super::host::gelu(x).unwrap_or_else(burn_gelu)
}

/// ReLU; on the tch backends one node whose backward is libtorch's `threshold_backward`.
pub fn relu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(feature = "tch")]
    let x = match super::tch::ops::relu(x) {
        Ok(y) => return y,
        Err(x) => x,
    };
    burn::tensor::activation::relu(x)
}

/// `conv.forward(x)`, on the host kernels (or libtorch's op on tch) where they apply.
pub fn conv2d<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    super::host::conv2d(conv, x).unwrap_or_else(|x| conv.forward(x))
}

/// `relu(conv.forward(x))`; on tch one node (the ReLU applied to each band of the host kernels'
/// output while it is in cache, its backward a mask of the incoming gradient).
pub fn conv2d_relu<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    #[cfg(feature = "tch")]
    let x = match super::tch::ops::conv2d_relu(conv, x) {
        Ok(y) => return y,
        Err(x) => x,
    };
    relu(conv2d(conv, x))
}

/// `c1(relu(c3(x)))`, a 3×3 convolution, ReLU and a 1×1 (the DPT heads' `output_conv2`); on
/// tch one node whose forward and backward run per band of rows (`nn::host::conv_tail`).
pub fn conv2d_relu_conv2d<B: Backend>(c3: &Conv2d<B>, c1: &Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    #[cfg(feature = "tch")]
    let x = match super::tch::ops::conv2d_relu_conv2d(c3, c1, x) {
        Ok(y) => return y,
        Err(x) => x,
    };
    conv2d(c1, conv2d_relu(c3, x))
}

/// `conv.forward(x)` for a transposed convolution, libtorch's op on tch.
pub fn conv_transpose2d<B: Backend>(conv: &burn::nn::conv::ConvTranspose2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    super::host::conv_transpose2d(conv, x).unwrap_or_else(|x| conv.forward(x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, Flex};
    use burn::nn::LinearConfig;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn fast_paths_equal_burn_ops() {
        let dev = Default::default();
        let l: Linear<Flex> = LinearConfig::new(24, 40).init(&dev);
        let x = Tensor::<Flex, 4>::random([2, 3, 5, 24], Distribution::Normal(0.0, 2.0), &dev);
        linear(&l, x.clone())
            .into_data()
            .assert_approx_eq::<f32>(&l.forward(x.clone()).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        let g = Tensor::<Flex, 1>::random([24], Distribution::Normal(0.0, 1.0), &dev);
        scale_last(x.clone(), g.clone()).into_data().assert_approx_eq::<f32>(
            &(x.clone() * g.reshape([1, 1, 1, 24])).into_data(),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
        // The host GELU's erf is within 6e-7 of libm's (host::gelu's test), so |GELU error| ≤
        // 0.5·|x|·6e-7: 3e-6 covers |x| ≤ 10 (5σ here). 1e-6 failed on a draw with |x| ≈ 8.
        gelu(x.clone())
            .into_data()
            .assert_approx_eq::<f32>(&burn_gelu(x.clone()).into_data(), Tolerance::rel_abs(1e-6, 3e-6));
        // Under autodiff the result still has a gradient.
        let xa = Tensor::<Autodiff<Flex>, 2>::from_data(x.reshape([30, 24]).into_data(), &dev).require_grad();
        let gr = gelu(xa.clone()).sum().backward();
        assert!(xa.grad(&gr).is_some());
    }

    /// The host LayerNorm against burn's, values and the gradients of x, γ and β, with and
    /// without autodiff; ε = 0.01 on an input of variance ~0.01, so a wrong ε would show.
    #[test]
    fn layer_norm_equals_burn_with_gradients() {
        type AD = Autodiff<Flex>;
        let dev = Default::default();
        let eps = 0.01;
        let mut ln: LayerNorm<AD> = burn::nn::LayerNormConfig::new(24).with_epsilon(eps).init(&dev);
        let r = |shape: [usize; 1]| Tensor::<AD, 1>::random(shape, Distribution::Normal(0.5, 1.0), &dev);
        ln.gamma = burn::module::Param::from_tensor(r([24]));
        ln.beta = Some(burn::module::Param::from_tensor(r([24])));
        let x0 = Tensor::<Flex, 3>::random([2, 7, 24], Distribution::Normal(0.3, 0.1), &dev);
        let w = Tensor::<AD, 3>::random([2, 7, 24], Distribution::Normal(0.0, 1.0), &dev);
        let run = |host: bool| {
            let x = Tensor::<AD, 3>::from_data(x0.clone().into_data(), &dev).require_grad();
            let y = if host { layer_norm(&ln, eps, x.clone()) } else { ln.forward(x.clone()) };
            let g = (y.clone() * w.clone()).sum().backward();
            let beta = ln.beta.as_ref().expect("bias");
            let grads = [x.grad(&g).expect("dx").into_data(), ln.gamma.grad(&g).expect("dγ").into_data()];
            (y.into_data(), grads, beta.grad(&g).expect("dβ").into_data())
        };
        let ((y, [gx, gg], gb), (ye, [gxe, gge], gbe)) = (run(true), run(false));
        let tol = Tolerance::rel_abs(1e-4, 1e-5);
        for (a, e) in [(y, ye), (gx, gxe), (gg, gge)] {
            a.assert_approx_eq::<f32>(&e, tol);
        }
        gb.assert_approx_eq::<f32>(&gbe, tol);
        let lf: LayerNorm<Flex> = burn::module::AutodiffModule::valid(&ln);
        layer_norm(&lf, eps, x0.clone())
            .into_data()
            .assert_approx_eq::<f32>(&lf.forward(x0).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
    }
}
