//! The tch versions of `nn::host`'s entry points, each one `Graph` (one libtorch op chain; one
//! node under autodiff) with the maths of the written-out path it replaces. Each hands its
//! inputs back on other backends and dtypes. No body returns a view of an input (burn would
//! take the output as an unshared buffer).

use super::conv::Spec;
use super::norm;
use super::unary::{Unary, unary};
use super::{Graph, all_float};
use burn::prelude::*;

/// LayerNorm over the last axis of `x` `[rows, C]` with `ln`'s affine, `eps` as `ln` was made
/// with: the host kernel (`norm`) for f32 CPU tensors with a bias of at most 2¹⁸ outputs, else
/// libtorch's fused `layer_norm` (burn's autodiff writes it as eight ops with backwards).
pub(crate) fn layer_norm<B: Backend>(
    x: Tensor<B, 2>,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
) -> Result<Tensor<B, 2>, Tensor<B, 2>> {
    if !all_float(&[&x]) {
        return Err(x);
    }
    let x = match &ln.beta {
        Some(beta) => match norm::layer_norm(x, ln.gamma.val(), beta.val(), eps) {
            Ok(y) => return Ok(y),
            Err(x) => x,
        },
        None => x,
    };
    layer_norm_graph(x, ln, eps)
}

/// [`layer_norm`] as one libtorch `layer_norm` (a `Graph` node).
pub(crate) fn layer_norm_graph<B: Backend>(
    x: Tensor<B, 2>,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
) -> Result<Tensor<B, 2>, Tensor<B, 2>> {
    let Some(g) = Graph::<B>::new() else { return Err(x) };
    let c = x.dims()[1] as i64;
    let g = g.input(x).input(ln.gamma.val());
    Ok(match &ln.beta {
        Some(beta) => g.input(beta.val()).run(&|t| t[0].layer_norm([c], Some(&t[1]), Some(&t[2]), eps as f64, false)),
        None => g.run(&|t| t[0].layer_norm([c], Some(&t[1]), None::<&tch::Tensor>, eps as f64, false)),
    })
}

/// VGGT's q/k path (`host::ln_rope2d`): `y` `[B, L, heads·hd]` → heads `[B, heads, L, hd]`,
/// LayerNorm over `hd` (`ln`'s affine, `eps`), then the 2-D RoPE of `rope2d::apply_rope2d`
/// (`x·cos + r·sin`, `r` the quarters `(-x₁, x₀, -x₃, x₂)`) with tables `[Bt, Ht, L, hd]`: on
/// the host kernel (`norm`) for f32 CPU tensors of at most 2¹⁸ outputs, else as one libtorch op
/// chain.
pub(crate) fn ln_rope2d<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
    rope: Option<(&Tensor<B, 4>, &Tensor<B, 4>)>,
) -> Result<Tensor<B, 4>, Tensor<B, 3>> {
    let (Some(beta), true) = (&ln.beta, all_float(&[&y])) else { return Err(y) };
    match norm::ln_rope2d_host(y, heads, ln.gamma.val(), beta.val(), eps, rope) {
        Ok(o) => Ok(o),
        Err(y) => ln_rope2d_graph(y, heads, ln, eps, rope),
    }
}

/// [`ln_rope2d`] as one libtorch op chain (a `Graph` node).
pub(crate) fn ln_rope2d_graph<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
    rope: Option<(&Tensor<B, 4>, &Tensor<B, 4>)>,
) -> Result<Tensor<B, 4>, Tensor<B, 3>> {
    let [b, n, c] = y.dims();
    let hd = c / heads;
    let (Some(g), Some(beta), true, 0) = (Graph::<B>::new(), &ln.beta, all_float(&[&y]), hd % 4) else {
        return Err(y);
    };
    let shape = [b as i64, n as i64, heads as i64, hd as i64];
    let g = g.input(y).input(ln.gamma.val()).input(beta.val());
    let norm = move |t: &[tch::Tensor]| {
        let x = t[0].view(shape).transpose(1, 2);
        x.layer_norm([hd as i64], Some(&t[1]), Some(&t[2]), eps as f64, false)
    };
    Ok(match rope {
        None => g.run(&norm),
        Some((cos, sin)) => g.input(cos.clone()).input(sin.clone()).run(&|t| {
            let x = norm(t);
            let q = (hd / 4) as i64;
            let p = |i: i64| x.narrow(3, i * q, q);
            let r = tch::Tensor::cat(&[p(1).neg(), p(0), p(3).neg(), p(2)], 3);
            &x * &t[3] + r * &t[4]
        }),
    })
}

/// The DiT's adaLN (`host::ada_norm`): `LN(x)·(1 + scale[g]) + shift[g]`, LayerNorm without
/// affine (`eps`), `x` `[G, R, D]`, `shift`, `scale` `[G, D]`.
pub(crate) fn ada_norm<B: Backend>(
    x: Tensor<B, 3>,
    shift: Tensor<B, 2>,
    scale: Tensor<B, 2>,
    eps: f32,
) -> Result<Tensor<B, 3>, (Tensor<B, 3>, Tensor<B, 2>, Tensor<B, 2>)> {
    let (Some(g), true) = (Graph::<B>::new(), all_float(&[&x]) && all_float(&[&shift, &scale])) else {
        return Err((x, shift, scale));
    };
    let d = x.dims()[2] as i64;
    Ok(g.input(x).input(shift).input(scale).run(&|t| {
        let n = t[0].layer_norm([d], None::<&tch::Tensor>, None::<&tch::Tensor>, eps as f64, false);
        (n * (t[2].unsqueeze(1) + 1.0)).g_add_(&t[1].unsqueeze(1))
    }))
}

/// `x + gate[g]·f` (`host::gated_add`) as one `addcmul`.
pub(crate) fn gated_add<B: Backend>(
    x: Tensor<B, 3>,
    gate: Tensor<B, 2>,
    f: Tensor<B, 3>,
) -> Result<Tensor<B, 3>, (Tensor<B, 3>, Tensor<B, 2>, Tensor<B, 3>)> {
    let (Some(g), true) = (Graph::<B>::new(), all_float(&[&x, &f]) && all_float(&[&gate])) else {
        return Err((x, gate, f));
    };
    Ok(g.input(x).input(gate).input(f).run(&|t| t[0].addcmul(&t[1].unsqueeze(1), &t[2])))
}

/// The DiT's q/k path (`host::qk_norm_rope`): per-head RMS norm (`w` `[hd]`, `eps`:
/// `x / √(mean x² + eps) · w`) of `y` `[B, L, heads·hd]`, heads to `[B, heads, L, hd]`, then
/// rotate-half RoPE with `(cos, sin)` `[P, hd]`, token `l` taking row `l mod P`.
pub(crate) fn qk_norm_rope<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    w: Tensor<B, 1>,
    rope: Option<(&Tensor<B, 2>, &Tensor<B, 2>)>,
    eps: f32,
) -> Result<Tensor<B, 4>, (Tensor<B, 3>, Tensor<B, 1>)> {
    let [b, l, c] = y.dims();
    let hd = c / heads;
    let fits = rope.is_none_or(|(cos, _)| cos.dims()[0] > 0 && l % cos.dims()[0] == 0);
    let (Some(g), true, true, 0) = (Graph::<B>::new(), all_float(&[&y]), fits, hd % 2) else {
        return Err((y, w));
    };
    let shape = [b as i64, l as i64, heads as i64, hd as i64];
    let g = g.input(y).input(w);
    let norm = move |t: &[tch::Tensor]| {
        let x = t[0].view(shape);
        let rms = x.square().mean_dim(Some([-1i64].as_slice()), true, None).g_add_scalar_(eps as f64).sqrt();
        (x / rms * &t[1]).transpose(1, 2)
    };
    Ok(match rope {
        None => g.run(&|t| norm(t).contiguous()),
        Some((cos, sin)) => g.input(cos.clone()).input(sin.clone()).run(&|t| {
            let x = norm(t);
            let h = (hd / 2) as i64;
            let r = tch::Tensor::cat(&[x.narrow(3, h, h).neg(), x.narrow(3, 0, h)], 3);
            let reps = l as i64 / t[2].size()[0];
            let tile = |r: &tch::Tensor| r.repeat([reps, 1]).view([1, 1, l as i64, hd as i64]);
            &x * tile(&t[2]) + r * tile(&t[3])
        }),
    })
}

/// `conv.forward(x)` through libtorch's `conv2d`, its backward ATen's `convolution_backward`
/// (`conv`; burn's writes the weight gradient as a convolution over the swapped batch and
/// channel axes). Symmetric padding only; other configurations come back.
pub(crate) fn conv2d<B: Backend>(
    conv: &burn::nn::conv::Conv2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    conv2d_then(conv, x, false)
}

/// `relu(conv.forward(x))` as one node: [`conv2d`] with the ReLU in its forward and its
/// backward (`threshold_backward` on the output) in front of the convolution's.
pub(crate) fn conv2d_relu<B: Backend>(
    conv: &burn::nn::conv::Conv2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    conv2d_then(conv, x, true)
}

fn conv2d_then<B: Backend>(
    conv: &burn::nn::conv::Conv2d<B>,
    x: Tensor<B, 4>,
    relu: bool,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    use burn::nn::PaddingConfig2d;
    let padding = match &conv.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(t, l, b, r) if t == b && l == r => [*t as i64, *l as i64],
        _ => return Err(x),
    };
    if !all_float(&[&x]) {
        return Err(x);
    }
    let spec = Spec {
        stride: conv.stride.map(|s| s as i64),
        padding,
        dilation: conv.dilation.map(|d| d as i64),
        groups: conv.groups as i64,
        transposed: None,
        relu,
    };
    super::conv::conv(x, conv.weight.val(), conv.bias.as_ref().map(|b| b.val()), spec)
}

/// `c1(relu(c3(x)))` as one node where the host tail kernels take it (`conv_tail`: the DPT
/// heads' `output_conv2`); the input comes back otherwise.
pub(crate) fn conv2d_relu_conv2d<B: Backend>(
    c3: &burn::nn::conv::Conv2d<B>,
    c1: &burn::nn::conv::Conv2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    #[cfg(target_arch = "x86_64")]
    return super::conv_tail::conv_relu_conv(c3, c1, x);
    #[cfg(not(target_arch = "x86_64"))]
    Err(x)
}

/// `conv.forward(x)` through libtorch's `conv_transpose2d`, as [`conv2d`].
pub(crate) fn conv_transpose2d<B: Backend>(
    conv: &burn::nn::conv::ConvTranspose2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    if !all_float(&[&x]) {
        return Err(x);
    }
    let i = |a: [usize; 2]| a.map(|v| v as i64);
    let spec = Spec {
        stride: i(conv.stride),
        padding: i(conv.padding),
        dilation: i(conv.dilation),
        groups: conv.groups as i64,
        transposed: Some(i(conv.padding_out)),
        relu: false,
    };
    super::conv::conv(x, conv.weight.val(), conv.bias.as_ref().map(|b| b.val()), spec)
}

/// Bilinear resize of `[N, C, H, W]` (`nn::resize::bilinear`'s maths, which are PyTorch's
/// `F.interpolate(mode="bilinear")`) through libtorch's `upsample_bilinear2d` and its backward
/// kernel; the written-out form is two dense interpolation matmuls, ~32 GFLOP for one
/// upsampling of the mid config's head features to 294×518.
pub(crate) fn bilinear<B: Backend>(
    x: Tensor<B, 4>,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    if !all_float(&[&x]) {
        return Err(x);
    }
    unary(x, Unary::Bilinear { out: [out_h as i64, out_w as i64], align_corners })
}

/// `max(x, 0)`, its backward one `threshold_backward` (burn's: a comparison and a `masked_fill`).
pub(crate) fn relu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Result<Tensor<B, D>, Tensor<B, D>> {
    if !all_float(&[&x]) {
        return Err(x);
    }
    unary(x, Unary::Relu)
}

/// VGGT's camera-head adaLN step (`host::gated_modulate`): `t + gate·(n·(1 + scale) + shift)`,
/// `m` = `[shift | scale | gate]` on the last axis.
pub(crate) fn gated_modulate<B: Backend>(
    n: Tensor<B, 3>,
    m: Tensor<B, 3>,
    t: Tensor<B, 3>,
) -> Result<Tensor<B, 3>, (Tensor<B, 3>, Tensor<B, 3>, Tensor<B, 3>)> {
    let c = n.dims()[2] as i64;
    let (Some(g), true, true) = (Graph::<B>::new(), all_float(&[&n, &m, &t]), m.dims()[2] as i64 == 3 * c) else {
        return Err((n, m, t));
    };
    Ok(g.input(n).input(m).input(t).run(&|x| {
        let (shift, scale, gate) = (x[1].narrow(2, 0, c), x[1].narrow(2, c, c), x[1].narrow(2, 2 * c, c));
        x[2].addcmul(&gate, &(&x[0] * (scale + 1.0) + shift))
    }))
}

/// One AdamW update on the host kernel (`host::adamw`) for f32 CPU tensors of the plain tch
/// backend (the trainers update the inner tensors); the inputs come back elsewhere.
pub(crate) fn adamw<B: Backend, const D: usize>(
    p: Tensor<B, D>,
    g: Tensor<B, 1>,
    m: Tensor<B, 1>,
    v: Tensor<B, 1>,
    k: &crate::nn::host::AdamStep,
) -> Result<(Tensor<B, D>, Tensor<B, 1>, Tensor<B, 1>), crate::nn::host::AdamInputs<B, D>> {
    use super::{Tch, cast, host_sdpa::elems, which};
    use burn::backend::libtorch::TchTensor;
    use burn::tensor::TensorPrimitive;
    use burn::tensor::ops::FloatTensor;
    if which::<B>() != Some(Tch::Plain) {
        return Err((p, g, m, v));
    }
    let dims = p.dims();
    let n = p.shape().num_elements();
    let to = |t: Tensor<B, 1>| cast::<FloatTensor<B>, TchTensor>(t.into_primitive().tensor()).expect("B is LibTorch");
    let from = |t: TchTensor| Tensor::<B, 1>::from_primitive(TensorPrimitive::Float(cast(t).expect("B is LibTorch")));
    let ts = [to(p.reshape([n])), to(g), to(m), to(v)];
    if !ts.iter().all(|t| t.tensor.device() == tch::Device::Cpu && t.tensor.kind() == tch::Kind::Float) {
        let [p, g, m, v] = ts.map(from);
        return Err((p.reshape(dims), g, m, v));
    }
    let c = ts.each_ref().map(|t| t.tensor.contiguous());
    let out: [tch::Tensor; 3] =
        std::array::from_fn(|_| tch::Tensor::empty([n as i64], (tch::Kind::Float, tch::Device::Cpu)));
    // SAFETY: each output is fresh, contiguous, f32 on the CPU, of n elements, and referred to by
    // nothing else while the kernel writes it.
    let w = out.each_ref().map(|t| unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) });
    crate::nn::host::adamw::kernel([elems(&c[0]), elems(&c[1]), elems(&c[2]), elems(&c[3])], k, w);
    let [p1, m1, v1] = out.map(|t| from(TchTensor::new(t)));
    Ok((p1.reshape(dims), m1, v1))
}
