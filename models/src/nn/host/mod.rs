//! CPU kernels for Flex and `Autodiff<Flex>` (attention, 3×3/1×1 convolution, GELU, linear
//! layers, the DiT's elementwise chains), and the one place that decides whether they run. Each
//! entry point returns `Err(inputs)` when the kernels do not apply (another backend, another
//! dtype or shape), and the caller runs burn's op.
//!
//! The backend check is a `TypeId` comparison (`is_flex`) and the autodiff kernels take their
//! tensors by a safe `Any` downcast to `Autodiff<Flex>`, so model code stays generic over
//! `B: Backend`. Without the crate's `flex` feature none of this is compiled and every entry
//! point hands its inputs back.
//!
//! Modules: `pool` (worker count, parallel chunks), `rows` (row-parallel helpers), `buf` (host
//! buffers of Flex tensors; used by all Flex paths), `attention` (forward) and `attention_bwd`
//! (backward kernels) ← `attention_grad` (the node for `Autodiff<Flex>`), `conv` (forward) ←
//! `conv_grad`, `gelu`, `modulate` (the DiT's adaLN norm, gated residual and qk-norm + RoPE) ←
//! `modulate_grad`, `linear`, `ln_rope2d` (VGGT's q/k LayerNorm + 2-D RoPE kernels) ←
//! `ln_rope2d_grad` (its Flex op and node), `bilinear_kernel` (resize and its adjoint) ←
//! `bilinear` (Flex's op and node), `bf16` (bf16
//! inference on Flex: the linear layers, attention and convolutions through the AVX-512 BF16
//! GEMM `gemm_bf16` ← `attention_bf16`, `conv_bf16`; the other kernels on f32 copies).
//! `pool`, `rows`, `attention`, `attention_bwd`, `ln_rope2d` and `bilinear_kernel` are
//! backend-free: the tch paths (`nn::tch`) run them too. `conv_cols` (few-channel convolutions
//! as banded im2col GEMMs, forward and backward, or `conv3x3_avx512`'s direct kernels) is
//! backend-free but only the tch paths use it.

use burn::nn::conv::Conv2d;
use burn::prelude::*;

pub(crate) mod adamw;
pub use adamw::{AdamInputs, AdamStep, adamw};
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) mod attention;
#[cfg(all(feature = "flex", target_arch = "x86_64"))]
mod attention_bf16;
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) mod attention_bwd;
#[cfg(feature = "flex")]
mod attention_grad;
#[cfg(feature = "flex")]
mod bf16;
#[cfg(feature = "flex")]
mod bilinear;
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) mod bilinear_kernel;
#[cfg(feature = "flex")]
mod buf;
#[cfg(feature = "flex")]
mod conv;
#[cfg(all(feature = "tch", target_arch = "x86_64"))]
mod conv3x3_avx512;
#[cfg(all(feature = "flex", target_arch = "x86_64"))]
mod conv_bf16;
#[cfg(feature = "tch")]
pub(crate) mod conv_cols;
#[cfg(all(test, feature = "tch"))]
mod conv_cols_tests;
#[cfg(feature = "flex")]
mod conv_grad;
#[cfg(all(feature = "tch", target_arch = "x86_64"))]
pub(crate) mod conv_tail;
#[cfg(feature = "flex")]
mod gelu;
#[cfg(all(feature = "flex", target_arch = "x86_64"))]
mod gemm_bf16;
#[cfg(feature = "flex")]
mod linear;
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) mod ln_rope2d;
#[cfg(feature = "flex")]
mod ln_rope2d_grad;
#[cfg(all(test, feature = "flex"))]
mod ln_rope2d_tests;
#[cfg(feature = "flex")]
mod modulate;
#[cfg(feature = "flex")]
mod modulate_grad;
#[cfg(all(test, feature = "flex"))]
mod modulate_tests;
#[cfg(any(feature = "flex", feature = "tch"))]
mod pool;
mod rates;
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) mod rows;

pub use rates::{bf16_linear_gflops, direct_gemm_gflops, tch_gemm_note};

/// Whether `B` is Flex itself (tensors in host memory, no autodiff).
pub fn is_flex<B: Backend>() -> bool {
    #[cfg(feature = "flex")]
    return std::any::TypeId::of::<B>() == std::any::TypeId::of::<burn::backend::Flex>();
    #[cfg(not(feature = "flex"))]
    return false;
}

#[cfg(feature = "flex")]
fn all_f32<B: Backend>(t: &[&Tensor<B, 4>]) -> bool {
    t.iter().all(|t| t.dtype() == burn::tensor::DType::F32)
}

pub(crate) type Qkv<B> = (Tensor<B, 4>, Tensor<B, 4>, Tensor<B, 4>);

/// `(q, k, v)` as tensors of backend `T` when `B` is `T` (a safe `Any` downcast); otherwise
/// handed back unchanged.
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) fn downcast_qkv<B: Backend, T: Backend>(
    q: Tensor<B, 4>,
    k: Tensor<B, 4>,
    v: Tensor<B, 4>,
) -> Result<Qkv<T>, Qkv<B>> {
    use std::any::Any;
    let q = match (Box::new(q) as Box<dyn Any>).downcast::<Tensor<T, 4>>() {
        Ok(q) => *q,
        Err(q) => return Err((*q.downcast::<Tensor<B, 4>>().expect("a Tensor<B, 4>"), k, v)),
    };
    let cast = |t: Tensor<B, 4>| *(Box::new(t) as Box<dyn Any>).downcast::<Tensor<T, 4>>().expect("B is T");
    Ok((q, cast(k), cast(v)))
}

/// The inverse of `downcast_qkv` for a result: `T` is `B`.
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) fn upcast<T: Backend, B: Backend, const D: usize>(t: Tensor<T, D>) -> Tensor<B, D> {
    *(Box::new(t) as Box<dyn std::any::Any>).downcast::<Tensor<B, D>>().expect("T is B")
}

/// Attention without autodiff on Flex: q, k `[B, H, N, D]`, v `[B, H, M, Dv]` → `[B, N, H·Dv]`
/// (token layout, ready for the output projection).
pub fn sdpa_forward<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Result<Tensor<B, 3>, Qkv<B>> {
    #[cfg(feature = "flex")]
    if is_flex::<B>() && all_f32(&[&q, &k, &v]) {
        return Ok(attention::host_sdpa(q, k, v));
    }
    #[cfg(feature = "flex")]
    if bf16::flex_bf16(&[&q, &k, &v]) {
        return Ok(bf16::sdpa(q, k, v));
    }
    Err((q, k, v))
}

/// Attention on `Autodiff<Flex>` with its own block-wise backward, or on `Autodiff<LibTorch>`
/// with libtorch's (`nn::tch`); same layout as `sdpa_forward`.
pub fn sdpa_autodiff<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Result<Tensor<B, 3>, Qkv<B>> {
    #[cfg(feature = "flex")]
    let (q, k, v) = match all_f32(&[&q, &k, &v]) {
        true => match attention_grad::try_sdpa(q, k, v) {
            Ok(o) => return Ok(o),
            Err(t) => t,
        },
        false => (q, k, v),
    };
    #[cfg(feature = "tch")]
    let (q, k, v) = match super::tch::try_sdpa(q, k, v) {
        Ok(o) => return Ok(o),
        Err(t) => t,
    };
    Err((q, k, v))
}

/// Either of the two above, whichever applies.
pub fn sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Result<Tensor<B, 3>, Qkv<B>> {
    sdpa_forward(q, k, v).or_else(|(q, k, v)| sdpa_autodiff(q, k, v))
}

/// VGGT's per-head q/k LayerNorm (`ln`, eps `eps`) then its 2-D RoPE (`rope`: cos and sin
/// `[Bt, Ht, Lt, hd]`, each leading size 1 or the input's), from `y` `[B, L, heads·hd]`
/// (a q or k slice of the qkv projection) to `[B, heads, L, hd]`, as one op on Flex and one
/// node on `Autodiff<Flex>` (the tables are constants there: they get no gradient). `y` comes
/// back when the kernel does not apply (another backend or dtype, a LayerNorm without bias,
/// `hd` not a multiple of 4, tables that do not broadcast).
pub fn ln_rope2d<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
    rope: Option<(&Tensor<B, 4>, &Tensor<B, 4>)>,
) -> Result<Tensor<B, 4>, Tensor<B, 3>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::ln_rope2d(y, heads, ln, eps, rope);
    }
    #[cfg(feature = "flex")]
    if let Some(beta) = &ln.beta {
        if bf16::flex_bf16(&[&y]) {
            let rope = rope.map(|(c, s)| (bf16::to_f32(c.clone()), bf16::to_f32(s.clone())));
            let rope = rope.as_ref().map(|(c, s)| (c, s));
            let (g, b) = (bf16::to_f32(ln.gamma.val()), bf16::to_f32(beta.val()));
            return match ln_rope2d_grad::ln_rope2d_op(bf16::to_f32(y.clone()), heads, g, b, eps, rope) {
                Ok(o) => Ok(bf16::to_bf16(o)),
                Err(_) => Err(y),
            };
        }
        return ln_rope2d_grad::ln_rope2d_op(y, heads, ln.gamma.val(), beta.val(), eps, rope);
    }
    let _ = (heads, ln, eps, rope);
    Err(y)
}

/// LayerNorm over the last axis of `x` `[rows, C]` with `ln`'s affine (it must have a bias; `eps`
/// as `ln` was made with: burn keeps LayerNorm's epsilon private) as one op on Flex and one node
/// on `Autodiff<Flex>` (`ln_rope2d` with one head and no rotation, rows in parallel), where
/// burn's autodiff writes it out as eight broadcast ops, each with its backward (a
/// [2346, 384] forward+backward 13.6 → 5.4 ms). `x` comes back otherwise (another backend,
/// not f32, `C` not a multiple of 4).
pub fn layer_norm<B: Backend>(
    x: Tensor<B, 2>,
    ln: &burn::nn::LayerNorm<B>,
    eps: f32,
) -> Result<Tensor<B, 2>, Tensor<B, 2>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::layer_norm(x, ln, eps);
    }
    #[cfg(feature = "flex")]
    if ln.beta.is_some() {
        let [rows, c] = x.dims();
        return ln_rope2d(x.reshape([rows, 1, c]), 1, ln, eps, None)
            .map(|y| y.reshape([rows, c]))
            .map_err(|y| y.reshape([rows, c]));
    }
    let _ = (ln, eps);
    Err(x)
}

/// Exact GELU on Flex (all cores) or `Autodiff<Flex>` (with its host backward).
pub fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Result<Tensor<B, D>, Tensor<B, D>> {
    #[cfg(feature = "flex")]
    if x.dtype() == burn::tensor::DType::F32 {
        if is_flex::<B>() {
            return Ok(gelu::host_gelu(x));
        }
        return gelu::try_gelu(x);
    }
    #[cfg(feature = "flex")]
    if bf16::flex_bf16(&[&x]) {
        return Ok(bf16::gelu(x));
    }
    Err(x)
}

/// `(x, w, b)` handed back by [`linear`].
pub type LinearInputs<B> = (Tensor<B, 2>, Tensor<B, 2>, Option<Tensor<B, 1>>);

/// `x·w + b` for `x` `[rows, in]`, `w` `[in, out]`, `b` `[out]` on Flex or `Autodiff<Flex>`
/// (f32): the GEMM crate on the tensors' storage, without flex's copy of every matmul output
/// (`linear.rs`); under autodiff one node with the host backward. bf16 on Flex: `bf16::linear`.
pub fn linear<B: Backend>(
    x: Tensor<B, 2>,
    w: Tensor<B, 2>,
    b: Option<Tensor<B, 1>>,
) -> Result<Tensor<B, 2>, LinearInputs<B>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::linear(x, w, b);
    }
    #[cfg(feature = "flex")]
    {
        use buf::{back, cast};
        use burn::tensor::DType::{BF16, F32};
        let all = |d| x.dtype() == d && w.dtype() == d && b.as_ref().is_none_or(|b| b.dtype() == d);
        // bf16 only on plain Flex (inference); f32 on Flex and Autodiff<Flex>.
        let (bf16s, f32s) = (is_flex::<B>() && all(BF16), all(F32));
        if !bf16s && !f32s {
            return Err((x, w, b));
        }
        let x = match cast::<B, burn::backend::Flex, 2>(x) {
            Ok(x) => {
                let w = cast::<B, burn::backend::Flex, 2>(w).expect("B is Flex");
                let b = b.map(|b| cast::<B, burn::backend::Flex, 1>(b).expect("B is Flex"));
                return Ok(back(if bf16s { bf16::linear(x, w, b) } else { linear::linear_flex(x, w, b) }));
            }
            Err(x) => x,
        };
        type AD = burn::backend::Autodiff<burn::backend::Flex>;
        match cast::<B, AD, 2>(x) {
            Ok(x) => {
                let w = cast::<B, AD, 2>(w).expect("B is Autodiff<Flex>");
                let b = b.map(|b| cast::<B, AD, 1>(b).expect("B is Autodiff<Flex>"));
                Ok(back(linear::linear_ad(x, w, b)))
            }
            Err(x) => Err((x, w, b)),
        }
    }
    #[cfg(not(feature = "flex"))]
    Err((x, w, b))
}

/// `(x, shift, scale)` or `(x, gate, f)`: inputs handed back by [`ada_norm`], [`gated_add`].
pub type Modulated<B> = (Tensor<B, 3>, Tensor<B, 2>, Tensor<B, 2>);
pub type Gated<B> = (Tensor<B, 3>, Tensor<B, 2>, Tensor<B, 3>);

/// `LN(x)·(1 + scale[g]) + shift[g]` (LayerNorm without affine, `eps`) for `x` `[G, R, D]` and
/// per-group `shift`, `scale` `[G, D]`, on Flex or `Autodiff<Flex>` (one node, host backward).
pub fn ada_norm<B: Backend>(
    x: Tensor<B, 3>,
    shift: Tensor<B, 2>,
    scale: Tensor<B, 2>,
    eps: f32,
) -> Result<Tensor<B, 3>, Modulated<B>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::ada_norm(x, shift, scale, eps);
    }
    #[cfg(feature = "flex")]
    let (x, shift, scale) = match modulate_grad::ada_norm(x, shift, scale, eps) {
        Ok(y) => return Ok(y),
        Err(t) => t,
    };
    let _ = eps;
    Err((x, shift, scale))
}

/// `x + gate[g]·f` for `x`, `f` `[G, R, D]` and `gate` `[G, D]`, as [`ada_norm`].
pub fn gated_add<B: Backend>(x: Tensor<B, 3>, gate: Tensor<B, 2>, f: Tensor<B, 3>) -> Result<Tensor<B, 3>, Gated<B>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::gated_add(x, gate, f);
    }
    #[cfg(feature = "flex")]
    let (x, gate, f) = match modulate_grad::gated_add(x, gate, f) {
        Ok(y) => return Ok(y),
        Err(t) => t,
    };
    Err((x, gate, f))
}

/// `t + gate·(n·(1 + scale) + shift)` with `m` = `[shift | scale | gate]` `[B, S, 3C]` and `n`,
/// `t` `[B, S, C]` (the camera head's adaLN step): one libtorch op chain on the tch backends
/// (one node under autodiff); the inputs come back elsewhere.
pub fn gated_modulate<B: Backend>(
    n: Tensor<B, 3>,
    m: Tensor<B, 3>,
    t: Tensor<B, 3>,
) -> Result<Tensor<B, 3>, Triple<B>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::gated_modulate(n, m, t);
    }
    Err((n, m, t))
}

/// Three rank-3 tensors handed back by [`gated_modulate`].
pub type Triple<B> = (Tensor<B, 3>, Tensor<B, 3>, Tensor<B, 3>);

/// Per-head RMS norm (weight `w` `[hd]`, `eps`) then rotate-half RoPE (`(cos, sin)` `[P, hd]`,
/// token `l` taking row `l mod P`) of `y` `[B, L, heads·hd]`, giving `[B, heads, L, hd]`; as
/// [`ada_norm`].
pub fn qk_norm_rope<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    w: Tensor<B, 1>,
    rope: Option<(&Tensor<B, 2>, &Tensor<B, 2>)>,
    eps: f32,
) -> Result<Tensor<B, 4>, (Tensor<B, 3>, Tensor<B, 1>)> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::qk_norm_rope(y, heads, w, rope, eps);
    }
    #[cfg(feature = "flex")]
    let (y, w) = match modulate_grad::qk_norm_rope(y, heads, w, rope, eps) {
        Ok(t) => return Ok(t),
        Err(t) => t,
    };
    let _ = (heads, rope, eps);
    Err((y, w))
}

/// Bilinear resize of `[N, C, H, W]` to `out_h`×`out_w` (`nn::resize::bilinear`'s maths) on
/// Flex or `Autodiff<Flex>`, f32; `x` comes back otherwise.
pub fn bilinear<B: Backend>(
    x: Tensor<B, 4>,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::bilinear(x, out_h, out_w, align_corners);
    }
    #[cfg(feature = "flex")]
    if x.dtype() == burn::tensor::DType::F32 {
        if is_flex::<B>() {
            return Ok(bilinear::host_bilinear(x, out_h, out_w, align_corners));
        }
        return bilinear::try_bilinear(x, out_h, out_w, align_corners);
    }
    #[cfg(feature = "flex")]
    if bf16::flex_bf16(&[&x]) {
        return Ok(bf16::via_f32(x, |x| bilinear::host_bilinear(x, out_h, out_w, align_corners)));
    }
    let _ = (out_h, out_w, align_corners);
    Err(x)
}

/// `conv.forward(x)` for stride-1 3×3 (padding 1) and 1×1 convolutions on Flex or
/// `Autodiff<Flex>`.
pub fn conv2d<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::conv2d(conv, x);
    }
    #[cfg(feature = "flex")]
    if x.dtype() == burn::tensor::DType::F32 && conv::supported(conv) {
        if is_flex::<B>() {
            return Ok(conv::host_conv2d(conv, x));
        }
        return conv_grad::try_conv2d(conv, x);
    }
    #[cfg(feature = "flex")]
    if bf16::flex_bf16(&[&x]) && conv::supported(conv) {
        return Ok(bf16::conv2d(conv, x));
    }
    let _ = conv;
    Err(x)
}

/// `conv.forward(x)` for a transposed convolution: libtorch's on the tch backends, `x` back
/// elsewhere.
pub fn conv_transpose2d<B: Backend>(
    conv: &burn::nn::conv::ConvTranspose2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    #[cfg(feature = "tch")]
    if super::tch::which::<B>().is_some() {
        return super::tch::ops::conv_transpose2d(conv, x);
    }
    let _ = conv;
    Err(x)
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, Flex};

    #[test]
    fn the_backend_check_is_exact() {
        assert!(is_flex::<Flex>());
        assert!(!is_flex::<Autodiff<Flex>>());
        // Not f32: every entry point hands the input back.
        let x = Tensor::<Flex, 2>::zeros([2, 3], &Default::default()).cast(burn::tensor::FloatDType::F64);
        assert!(gelu(x).is_err());
    }
}
