//! Each libtorch path against burn's written-out ops on the same backend: values on `LibTorch`,
//! values and the gradients of every input on `Autodiff<LibTorch>`.

use super::{AD, T, linear::gemm_choice, ops};
use burn::nn::LayerNormConfig;
use burn::prelude::*;
use burn::tensor::Distribution;

pub(super) fn rand<B: Backend, const D: usize>(shape: [usize; D], dev: &B::Device) -> Tensor<B, D> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), dev)
}

pub(super) fn close<B: Backend, const D: usize>(got: Tensor<B, D>, want: Tensor<B, D>, what: &str) {
    assert_eq!(got.dims(), want.dims(), "{what}: shape");
    let (g, w) = (got.into_data(), want.into_data());
    // Largest difference over the largest value: sums in another order differ by ~1e-6 of it.
    let scale = w.iter::<f32>().map(f32::abs).fold(1e-6, f32::max);
    let err = g.iter::<f32>().zip(w.iter::<f32>()).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max) / scale;
    assert!(err < 2e-5, "{what}: max difference {err} of the largest value");
}

/// `run(inputs) → out` twice: through the libtorch path and through burn's ops; then the
/// gradients of `Σ out·w` for every input.
fn same_with_grads<const N: usize, const D: usize>(
    inputs: [Tensor<AD, 3>; N],
    fast: impl Fn(&[Tensor<AD, 3>]) -> Tensor<AD, D>,
    slow: impl Fn(&[Tensor<AD, 3>]) -> Tensor<AD, D>,
    what: &str,
) {
    let dev = Default::default();
    let leaves = || inputs.clone().map(|t| Tensor::<AD, 3>::from_data(t.into_data(), &dev).require_grad());
    let (a, b) = (leaves(), leaves());
    let (ya, yb) = (fast(&a), slow(&b));
    let w = Tensor::<AD, D>::random(ya.dims(), Distribution::Normal(0.0, 1.0), &dev);
    close(ya.clone(), yb.clone(), what);
    let (ga, gb) = ((ya * w.clone()).sum().backward(), (yb * w).sum().backward());
    for (i, (ta, tb)) in a.iter().zip(&b).enumerate() {
        let d = ta.grad(&ga).unwrap_or_else(|| panic!("{what}: no gradient for input {i}"));
        close(d, tb.grad(&gb).expect("burn's gradient"), &format!("{what}: d input {i}"));
    }
}

#[test]
fn layer_norm_and_linear_equal_burn_with_gradients() {
    let dev = Default::default();
    let ln = LayerNormConfig::new(24).with_epsilon(0.01).init::<AD>(&dev);
    let mut ln = ln;
    ln.gamma = ln.gamma.map(|_| rand([24], &dev));
    ln.beta = ln.beta.map(|b| b.map(|_| rand([24], &dev)));
    let x = rand::<AD, 3>([1, 37, 24], &dev).mul_scalar(0.1);
    let (ln1, ln2) = (ln.clone(), ln.clone());
    same_with_grads(
        [x],
        move |t| ops::layer_norm(t[0].clone().reshape([37, 24]), &ln1, 0.01).expect("tch path"),
        move |t| ln2.forward(t[0].clone().reshape([37, 24])),
        "layer_norm",
    );
    let (ln1, ln2) = (ln.clone(), ln.clone());
    same_with_grads(
        [rand::<AD, 3>([1, 37, 24], &dev).mul_scalar(0.1)],
        move |t| ops::layer_norm_graph(t[0].clone().reshape([37, 24]), &ln1, 0.01).expect("graph path"),
        move |t| ln2.forward(t[0].clone().reshape([37, 24])),
        "layer_norm (libtorch graph)",
    );
    // The linear layer on both GEMMs: the one chosen for this process and libtorch's own.
    for (m, k, n) in [(37, 24, 40), (300, 64, 96)] {
        let (x, w, b) =
            (rand::<AD, 3>([1, m, k], &dev), rand::<AD, 3>([1, k, n], &dev), rand::<AD, 3>([1, 1, n], &dev));
        same_with_grads(
            [x, w, b],
            |t| {
                let (x, w, b) = (t[0].clone().reshape([m, k]), t[1].clone().reshape([k, n]), t[2].clone().reshape([n]));
                super::linear(x, w, Some(b)).expect("tch path")
            },
            |t| t[0].clone().reshape([m, k]).matmul(t[1].clone().reshape([k, n])) + t[2].clone().reshape([1, n]),
            &format!("linear {m}×{k}×{n} ({:?})", gemm_choice()),
        );
    }
}

#[test]
fn the_gemm_crate_reads_strided_libtorch_tensors() {
    use tch::{Device, Kind};
    let a = tch::Tensor::randn([70, 33], (Kind::Float, Device::Cpu));
    let b = tch::Tensor::randn([50, 70], (Kind::Float, Device::Cpu)); // used transposed
    let bias = tch::Tensor::randn([50], (Kind::Float, Device::Cpu));
    let got = super::linear::crate_mm(&a.tr(), &b.tr(), Some(&bias));
    let want = bias.addmm(&a.tr(), &b.tr());
    let err = (&got - &want).abs().max().double_value(&[]);
    assert!(err < 1e-4, "gemm crate against addmm: {err}");
    assert_eq!(got.size(), [33, 50]);
    // Without a bias the output starts uninitialised: freed NaN buffers of its size, which the
    // allocator hands out again, must not show through; an empty inner dimension gives zeros.
    for _ in 0..4 {
        drop(tch::Tensor::full([33, 50], f64::NAN, (Kind::Float, Device::Cpu)));
        let got = super::linear::crate_mm(&a.tr(), &b.tr(), None);
        let err = (&got - a.tr().mm(&b.tr())).abs().max().double_value(&[]);
        assert!(err < 1e-4, "gemm crate without bias against mm: {err}");
    }
    let none = tch::Tensor::zeros([4, 0], (Kind::Float, Device::Cpu));
    let zero = super::linear::crate_mm(&none, &tch::Tensor::zeros([0, 3], (Kind::Float, Device::Cpu)), None);
    assert_eq!(zero.abs().sum(Kind::Float).double_value(&[]), 0.0);
}

#[test]
fn vggt_qk_path_equals_the_written_out_one() {
    let dev = Default::default();
    let (b, n, h, hd) = (2, 9, 3, 8);
    let ln = LayerNormConfig::new(hd).with_epsilon(1e-6).init::<AD>(&dev);
    let mut ln = ln;
    ln.gamma = ln.gamma.map(|_| rand([hd], &dev));
    ln.beta = ln.beta.map(|b| b.map(|_| rand([hd], &dev)));
    let cos = rand::<AD, 4>([b, 1, n, hd], &dev);
    let sin = rand::<AD, 4>([b, 1, n, hd], &dev);
    // The entry point (the host kernel here) and the libtorch graph it falls back to.
    for graph in [false, true] {
        let (ln1, ln2) = (ln.clone(), ln.clone());
        let (c1, s1, c2, s2) = (cos.clone(), sin.clone(), cos.clone(), sin.clone());
        let path = if graph { ops::ln_rope2d_graph::<AD> } else { ops::ln_rope2d::<AD> };
        same_with_grads(
            [rand([b, n, h * hd], &dev)],
            move |t| path(t[0].clone(), h, &ln1, 1e-6, Some((&c1, &s1))).expect("tch path"),
            move |t| {
                let x = ln2.forward(t[0].clone().reshape([b, n, h, hd]).swap_dims(1, 2));
                crate::nn::rope2d::apply_rope2d(x, &c2, &s2)
            },
            if graph { "ln_rope2d (libtorch graph)" } else { "ln_rope2d" },
        );
    }
}

#[test]
fn dit_modulation_paths_equal_the_written_out_ones() {
    let dev = Default::default();
    let (g, r, d) = (2, 5, 16);
    same_with_grads(
        [rand([g, r, d], &dev), rand([1, g, d], &dev), rand([1, g, d], &dev)],
        |t| ops::ada_norm(t[0].clone(), t[1].clone().squeeze_dim(0), t[2].clone().squeeze_dim(0), 1e-6).expect("tch"),
        |t| {
            let x = t[0].clone();
            let c = x.clone() - x.mean_dim(2);
            let n = c.clone() / c.powi_scalar(2).mean_dim(2).add_scalar(1e-6).sqrt();
            n * (t[2].clone().swap_dims(0, 1) + 1.0) + t[1].clone().swap_dims(0, 1)
        },
        "ada_norm",
    );
    same_with_grads(
        [rand([g, r, d], &dev), rand([1, g, d], &dev), rand([g, r, d], &dev)],
        |t| ops::gated_add(t[0].clone(), t[1].clone().squeeze_dim(0), t[2].clone()).expect("tch"),
        |t| t[0].clone() + t[1].clone().swap_dims(0, 1) * t[2].clone(),
        "gated_add",
    );
    let (b, l, h, hd, p) = (2, 6, 2, 8, 3);
    let (cos, sin) = (rand::<AD, 2>([p, hd], &dev), rand::<AD, 2>([p, hd], &dev));
    let (c1, s1, c2, s2) = (cos.clone(), sin.clone(), cos, sin);
    same_with_grads(
        [rand([b, l, h * hd], &dev), rand([1, 1, hd], &dev)],
        move |t| ops::qk_norm_rope(t[0].clone(), h, t[1].clone().reshape([hd]), Some((&c1, &s1)), 1e-5).expect("tch"),
        move |t| {
            let x = t[0].clone().reshape([b, l, h, hd]);
            let rms = x.clone().powi_scalar(2).mean_dim(3).add_scalar(1e-5).sqrt();
            let x = (x / rms * t[1].clone().reshape([1, 1, 1, hd])).swap_dims(1, 2);
            let tile = |r: &Tensor<AD, 2>| r.clone().repeat_dim(0, l / p).reshape([1, 1, l, hd]);
            let rot = Tensor::cat(vec![x.clone().narrow(3, hd / 2, hd / 2).neg(), x.clone().narrow(3, 0, hd / 2)], 3);
            x * tile(&c2) + rot * tile(&s2)
        },
        "qk_norm_rope",
    );
}

#[test]
fn plain_libtorch_runs_the_same_ops_and_other_backends_are_handed_back() {
    let dev = Default::default();
    let ln = LayerNormConfig::new(16).init::<T>(&dev);
    let x = rand::<T, 2>([7, 16], &dev);
    close(ops::layer_norm(x.clone(), &ln, 1e-5).expect("tch path"), ln.forward(x.clone()), "plain layer_norm");
    let w = rand::<T, 2>([16, 5], &dev);
    let got = super::linear(x.clone(), w.clone(), None).expect("tch path");
    close(got, x.matmul(w), "plain linear");
    type F = burn::backend::Flex;
    let fdev = Default::default();
    let lf = LayerNormConfig::new(16).init::<F>(&fdev);
    assert!(ops::layer_norm(Tensor::<F, 2>::zeros([2, 16], &fdev), &lf, 1e-5).is_err());
}

#[test]
fn relu_and_bilinear_equal_burn_with_gradients() {
    let dev = Default::default();
    same_with_grads(
        [rand([2, 6, 35], &dev)],
        |t| ops::relu(t[0].clone()).expect("tch path"),
        |t| burn::tensor::activation::relu(t[0].clone()),
        "relu",
    );
    for align in [true, false] {
        for (oh, ow) in [(11, 9), (3, 4)] {
            let x4 = |t: &[Tensor<AD, 3>]| t[0].clone().reshape([2, 3, 5, 7]);
            same_with_grads(
                [rand([2, 3, 35], &dev)],
                move |t| ops::bilinear(x4(t), oh, ow, align).expect("tch path"),
                move |t| crate::nn::resize::bilinear_matmul(x4(t), oh, ow, align),
                &format!("bilinear to {oh}×{ow}, align_corners {align}"),
            );
        }
    }
}

/// The host resize on tch equals libtorch's `upsample_bilinear2d` and its backward kernel, on a
/// non-contiguous input, inline (small) and on the pool (80 k output floats).
#[test]
fn host_bilinear_equals_libtorch_kernels() {
    let opts = (tch::Kind::Float, tch::Device::Cpu);
    for align in [true, false] {
        for out in [[23i64, 17], [6, 4], [97, 83]] {
            let x = tch::Tensor::randn([2, 12, 5, 10], opts).permute([0, 2, 1, 3]);
            let g = tch::Tensor::randn([2, 5, out[0], out[1]], opts);
            let op = super::unary::Unary::Bilinear { out, align_corners: align };
            let (y, dx) = super::unary::forward_and_backward(&op, &x, &g);
            let y_ref = x.upsample_bilinear2d(out, align, None, None);
            let dx_ref = tch::Tensor::upsample_bilinear2d_backward(&g, out, x.size(), align, None, None);
            let what = format!("{out:?}, align_corners {align}");
            // PyTorch computes the source positions in f32 and `taps` in f64 (~1e-6 apart), and
            // each input's gradient sums up to ~400 outputs' in another order: errors relative
            // to the largest element.
            let err = |a: &tch::Tensor, b: &tch::Tensor| {
                let e = (a - b).abs().max().double_value(&[]);
                e / b.abs().max().double_value(&[]).max(1.0)
            };
            assert!(err(&y, &y_ref) <= 1e-5, "values {what}: {}", err(&y, &y_ref));
            assert!(err(&dx, &dx_ref) <= 1e-5, "input gradient {what}: {}", err(&dx, &dx_ref));
        }
    }
}

/// LayerNorm written out, with γ and β as inputs (so their gradients are checked too).
fn ln_written_out<const D: usize>(x: Tensor<AD, D>, g: Tensor<AD, 1>, b: Tensor<AD, 1>, eps: f32) -> Tensor<AD, D> {
    let c = x.clone() - x.clone().mean_dim(D - 1);
    let n = c.clone() / c.powi_scalar(2).mean_dim(D - 1).add_scalar(eps).sqrt();
    let shape: [usize; D] = std::array::from_fn(|i| if i == D - 1 { g.dims()[0] } else { 1 });
    n * g.reshape(shape) + b.reshape(shape)
}

#[test]
fn host_layer_norms_equal_burn_with_gradients_of_gamma_and_beta() {
    let dev = Default::default();
    let (rows, c) = (37, 24);
    let v = |t: &Tensor<AD, 3>| t.clone().reshape([c]);
    same_with_grads(
        [rand([1, rows, c], &dev), rand([1, 1, c], &dev), rand([1, 1, c], &dev)],
        move |t| super::norm::layer_norm(t[0].clone().reshape([rows, c]), v(&t[1]), v(&t[2]), 1e-3).expect("host"),
        move |t| ln_written_out(t[0].clone().reshape([rows, c]), v(&t[1]), v(&t[2]), 1e-3),
        "host layer_norm",
    );
    // The q/k path with tables broadcast over heads and batch, then over batch only; its input
    // the k slice of a qkv projection (read in place, tokens 3·C apart).
    let (b, n, h, hd) = (2, 9, 3, 8);
    let c = h * hd;
    for tab in [[1, 1, n, hd], [1, h, n, hd]] {
        let (cos, sin) = (rand::<AD, 4>(tab, &dev), rand::<AD, 4>(tab, &dev));
        let (c1, s1, c2, s2) = (cos.clone(), sin.clone(), cos, sin);
        let v = |t: &Tensor<AD, 3>| t.clone().reshape([hd]);
        let k = move |t: &Tensor<AD, 3>| t.clone().narrow(2, c, c);
        same_with_grads(
            [rand([b, n, 3 * c], &dev), rand([1, 1, hd], &dev), rand([1, 1, hd], &dev)],
            move |t| {
                super::norm::ln_rope2d_host(k(&t[0]), h, v(&t[1]), v(&t[2]), 1e-6, Some((&c1, &s1))).expect("host")
            },
            move |t| {
                let x = k(&t[0]).reshape([b, n, h, hd]).swap_dims(1, 2);
                crate::nn::rope2d::apply_rope2d(ln_written_out(x, v(&t[1]), v(&t[2]), 1e-6), &c2, &s2)
            },
            "host ln_rope2d",
        );
    }
    // Where the kernel does not apply (C not a multiple of 4) the input comes back.
    let x = rand::<AD, 2>([5, 22], &dev);
    assert!(super::norm::layer_norm(x, rand([22], &dev), rand([22], &dev), 1e-5).is_err());
}

/// The one-pass AdamW update on plain tch equals the op chain it replaces (`train::optim`'s)
/// within rounding (libtorch's vectorised loops may round a division by a scalar differently
/// from IEEE `a / b`; on Flex the two are equal bit for bit); `Autodiff<LibTorch>` tensors
/// come back.
#[test]
fn adamw_host_update_equals_the_op_chain() {
    use crate::nn::host::{AdamStep, adamw};
    let dev = Default::default();
    let k = AdamStep::new(2, 1e-3, [0.9, 0.999], 1e-8, 0.01, 0.5);
    for n in [5, 50_001] {
        let r = |lo: f64| Tensor::<T, 1>::random([n], Distribution::Uniform(lo, 1.0), &dev);
        let (p, g, m, v) = (r(-1.0).reshape([n, 1]), r(-1.0), r(-1.0), r(0.0));
        let (pk, mk, vk) =
            adamw(p.clone(), g.clone(), m.clone(), v.clone(), &k).unwrap_or_else(|_| panic!("plain tch, f32 CPU"));
        let g = g * k.clip;
        let m1 = m * k.b1 + g.clone() * k.one_b1;
        let v1 = v * k.b2 + g.clone() * g * k.one_b2;
        let delta = (m1.clone() / (v1.clone().sqrt() / k.sqrt_bc2 + k.eps)) * k.lr_bc1;
        let p1 = p * k.decay - delta.reshape([n, 1]);
        let tol = burn::tensor::Tolerance::<f32>::rel_abs(1e-6, 1e-7);
        pk.into_data().assert_approx_eq::<f32>(&p1.into_data(), tol);
        mk.into_data().assert_approx_eq::<f32>(&m1.into_data(), tol);
        vk.into_data().assert_approx_eq::<f32>(&v1.into_data(), tol);
    }
    let a = |t: Tensor<T, 1>| Tensor::<AD, 1>::from_inner(t);
    let z = || Tensor::<T, 1>::zeros([3], &dev);
    assert!(adamw(a(z()), a(z()), a(z()), a(z()), &k).is_err(), "autodiff tensors are not the trainers' inner ones");
}
