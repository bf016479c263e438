//! The tch convolution node (`conv`) against burn's own convolutions, with every gradient.

use super::tests::{close, rand};
use super::{AD, T, ops};
use burn::prelude::*;
use burn::tensor::Distribution;

/// `fast(x)` and `slow(x)` on copies of `x`: the values, then the gradients of `Σ out·w` for `x`
/// and for each of `params` (the module's weight and bias, read from each backward).
fn module_same_with_grads(
    x: Tensor<AD, 4>,
    fast: impl Fn(Tensor<AD, 4>) -> Tensor<AD, 4>,
    slow: impl Fn(Tensor<AD, 4>) -> Tensor<AD, 4>,
    params: &[&dyn Fn(&burn::backend::autodiff::grads::Gradients) -> Option<Tensor<T, 4>>],
    what: &str,
) {
    let dev = Default::default();
    let leaf = || Tensor::<AD, 4>::from_data(x.clone().into_data(), &dev).require_grad();
    let (xa, xb) = (leaf(), leaf());
    let (ya, yb) = (fast(xa.clone()), slow(xb.clone()));
    close(ya.clone(), yb.clone(), what);
    let w = Tensor::<AD, 4>::random(ya.dims(), Distribution::Normal(0.0, 1.0), &dev);
    let (ga, gb) = ((ya * w.clone()).sum().backward(), (yb * w).sum().backward());
    close(xa.grad(&ga).expect("dx"), xb.grad(&gb).expect("burn's dx"), &format!("{what}: dx"));
    for (i, p) in params.iter().enumerate() {
        let want = p(&gb).unwrap_or_else(|| panic!("{what}: burn's gradient of param {i}"));
        close(
            p(&ga).unwrap_or_else(|| panic!("{what}: no gradient of param {i}")),
            want,
            &format!("{what}: param {i}"),
        );
    }
}

#[test]
fn convolutions_equal_burn_with_gradients() {
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
    let dev = Default::default();
    // 3×3 "same", the DPT resize layers' stride-2 3×3, a 1×1 without bias, and a grouped,
    // dilated one (every hyper-parameter ATen's convolution_backward is given).
    let convs = [
        Conv2dConfig::new([3, 4], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
        Conv2dConfig::new([3, 5], [3, 3]).with_stride([2, 2]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
        Conv2dConfig::new([3, 2], [1, 1]).with_bias(false),
        Conv2dConfig::new([3, 6], [3, 2])
            .with_groups(3)
            .with_dilation([2, 1])
            .with_padding(PaddingConfig2d::Explicit(1, 2, 1, 2)),
    ];
    for (i, cfg) in convs.into_iter().enumerate() {
        let conv = cfg.init::<AD>(&dev);
        let dw = |g: &_| conv.weight.grad(g);
        let db = |g: &_| conv.bias.as_ref().and_then(|b| b.grad(g)).map(|t| t.reshape([1, 1, 1, -1]));
        let params: Vec<&dyn Fn(&_) -> _> = if conv.bias.is_some() { vec![&dw, &db] } else { vec![&dw] };
        module_same_with_grads(
            rand([2, 3, 9, 8], &dev),
            |x| ops::conv2d(&conv, x).expect("tch path"),
            |x| conv.forward(x),
            &params,
            &format!("conv2d {i}"),
        );
    }
    // With the ReLU in the node: on the host kernels (3×3 same) and on libtorch's (stride 2).
    let relu_convs = [
        Conv2dConfig::new([3, 4], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
        Conv2dConfig::new([3, 5], [3, 3]).with_stride([2, 2]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
        // 8 → 16 channels: the direct AVX-512 kernels where the CPU has them.
        Conv2dConfig::new([8, 16], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
    ];
    for (i, cfg) in relu_convs.into_iter().enumerate() {
        let conv = cfg.init::<AD>(&dev);
        let dw = |g: &_| conv.weight.grad(g);
        let db = |g: &_| conv.bias.as_ref().and_then(|b| b.grad(g)).map(|t| t.reshape([1, 1, 1, -1]));
        module_same_with_grads(
            rand([2, conv.weight.dims()[1], 9, 8], &dev),
            |x| ops::conv2d_relu(&conv, x).expect("tch path"),
            |x| burn::tensor::activation::relu(conv.forward(x)),
            &[&dw, &db],
            &format!("conv2d + relu {i}"),
        );
    }
    // The DPT resize layers' 2×2 stride 2, and a 3×3 with padding and output padding.
    let convts = [
        ConvTranspose2dConfig::new([3, 4], [2, 2]).with_stride([2, 2]),
        ConvTranspose2dConfig::new([3, 2], [3, 3]).with_stride([2, 2]).with_padding([1, 1]).with_padding_out([1, 1]),
    ];
    for (i, cfg) in convts.into_iter().enumerate() {
        let convt = cfg.init::<AD>(&dev);
        let dw = |g: &_| convt.weight.grad(g);
        let db = |g: &_| convt.bias.as_ref().and_then(|b| b.grad(g)).map(|t| t.reshape([1, 1, 1, -1]));
        module_same_with_grads(
            rand([2, 3, 5, 6], &dev),
            |x| ops::conv_transpose2d(&convt, x).expect("tch path"),
            |x| convt.forward(x),
            &[&dw, &db],
            &format!("conv_transpose2d {i}"),
        );
    }
}

/// Frozen weights give the input's gradient only, an untracked input the weights' only, each
/// equal to burn's.
#[test]
fn convolution_gradients_follow_what_is_tracked() {
    use burn::module::Module;
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    let dev = Default::default();
    let conv = Conv2dConfig::new([3, 4], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init::<AD>(&dev);
    let x = rand::<AD, 4>([2, 3, 7, 6], &dev);
    let w = Tensor::<AD, 4>::random([2, 4, 7, 6], Distribution::Normal(0.0, 1.0), &dev);
    let loss = |y: Tensor<AD, 4>| (y * w.clone()).sum().backward();

    let frozen = conv.clone().no_grad();
    let (xa, xb) = (x.clone().detach().require_grad(), x.clone().detach().require_grad());
    let (ga, gb) = (loss(ops::conv2d(&frozen, xa.clone()).expect("tch path")), loss(frozen.forward(xb.clone())));
    close(xa.grad(&ga).expect("dx"), xb.grad(&gb).expect("burn's dx"), "frozen conv: dx");
    assert!(frozen.weight.grad(&ga).is_none(), "a frozen weight got a gradient");

    let plain = x.detach();
    let (ga, gb) = (loss(ops::conv2d(&conv, plain.clone()).expect("tch path")), loss(conv.forward(plain)));
    close(conv.weight.grad(&ga).expect("dw"), conv.weight.grad(&gb).expect("burn's dw"), "untracked input: dw");
    let db = |g: &_| conv.bias.as_ref().and_then(|b| b.grad(g)).expect("db");
    close(db(&ga), db(&gb), "untracked input: db");
}

/// The DPT tail `c1(relu(c3(x)))` as one node (`conv_tail`): values and the gradients of the
/// input and all four parameters equal burn's three ops, over several bands of rows; frozen
/// weights give the input's gradient only; on `LibTorch` alone the forward is the same.
#[test]
fn the_tail_node_equals_burn_with_gradients() {
    use burn::module::{AutodiffModule, Module};
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::activation::relu;
    let dev = Default::default();
    let c3 = Conv2dConfig::new([8, 16], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init::<AD>(&dev);
    let c1 = Conv2dConfig::new([16, 3], [1, 1]).init::<AD>(&dev);
    if !std::arch::is_x86_feature_detected!("avx512f") {
        // Without AVX-512F the node declines and the three ops run.
        assert!(ops::conv2d_relu_conv2d(&c3, &c1, rand([1, 8, 4, 4], &dev)).is_err(), "tail node without AVX-512F");
        return;
    }
    let w = |c: &burn::nn::conv::Conv2d<AD>, g: &_| c.weight.grad(g);
    let b = |c: &burn::nn::conv::Conv2d<AD>, g: &_| {
        c.bias.as_ref().and_then(|b| b.grad(g)).map(|t| t.reshape([1, 1, 1, -1]))
    };
    let (dw3, db3, dw1, db1) = (|g: &_| w(&c3, g), |g: &_| b(&c3, g), |g: &_| w(&c1, g), |g: &_| b(&c1, g));
    let x = rand([2, 8, 19, 21], &dev);
    module_same_with_grads(
        x.clone(),
        |x| ops::conv2d_relu_conv2d(&c3, &c1, x).expect("tch path"),
        |x| c1.forward(relu(c3.forward(x))),
        &[&dw3, &db3, &dw1, &db1],
        "conv tail",
    );
    let (f3, f1) = (c3.clone().no_grad(), c1.clone().no_grad());
    let (xa, xb) = (x.clone().detach().require_grad(), x.clone().detach().require_grad());
    let gw = Tensor::<AD, 4>::random([2, 3, 19, 21], Distribution::Normal(0.0, 1.0), &dev);
    let loss = |y: Tensor<AD, 4>| (y * gw.clone()).sum().backward();
    let ga = loss(ops::conv2d_relu_conv2d(&f3, &f1, xa.clone()).expect("tch path"));
    let gb = loss(f1.forward(relu(f3.forward(xb.clone()))));
    close(xa.grad(&ga).expect("dx"), xb.grad(&gb).expect("burn's dx"), "frozen tail: dx");
    assert!(
        f3.weight.grad(&ga).is_none() && f1.bias.as_ref().expect("bias").grad(&ga).is_none(),
        "frozen weights got gradients"
    );
    let (p3, p1) = (c3.valid(), c1.valid());
    let xp = x.inner();
    close(
        ops::conv2d_relu_conv2d(&p3, &p1, xp.clone()).expect("tch path"),
        p1.forward(relu(p3.forward(xp))),
        "conv tail on LibTorch",
    );
}
