//! CPU kernels for Flex and `Autodiff<Flex>` (attention, 3×3/1×1 convolution, GELU), and the
//! one place that decides whether they run. Each entry point returns `Err(inputs)` when the
//! kernels do not apply (another backend, another dtype or shape), and the caller runs burn's op.
//!
//! The backend check is a `TypeId` comparison (`is_flex`) and the autodiff kernels take their
//! tensors by a safe `Any` downcast to `Autodiff<Flex>`, so model code stays generic over
//! `B: Backend`. Without the crate's `flex` feature none of this is compiled and every entry
//! point hands its inputs back.
//!
//! Modules: `buf` (host buffers, worker count; used by all), `attention` (forward) ←
//! `attention_grad` (its backward node), `conv` (forward) ← `conv_grad`, `gelu`.

use burn::nn::conv::Conv2d;
use burn::prelude::*;

#[cfg(feature = "flex")]
mod attention;
#[cfg(feature = "flex")]
mod attention_grad;
#[cfg(feature = "flex")]
mod buf;
#[cfg(feature = "flex")]
mod conv;
#[cfg(feature = "flex")]
mod conv_grad;
#[cfg(feature = "flex")]
mod gelu;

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
    Err((q, k, v))
}

/// Attention on `Autodiff<Flex>` with its own block-wise backward, or on `Autodiff<LibTorch>`
/// with libtorch's (`nn::tch_sdpa`); same layout as `sdpa_forward`.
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
    let (q, k, v) = match super::tch_sdpa::try_sdpa(q, k, v) {
        Ok(o) => return Ok(o),
        Err(t) => t,
    };
    Err((q, k, v))
}

/// Either of the two above, whichever applies.
pub fn sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Result<Tensor<B, 3>, Qkv<B>> {
    sdpa_forward(q, k, v).or_else(|(q, k, v)| sdpa_autodiff(q, k, v))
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
    Err(x)
}

/// `conv.forward(x)` for stride-1 3×3 (padding 1) and 1×1 convolutions on Flex or
/// `Autodiff<Flex>`.
pub fn conv2d<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    #[cfg(feature = "flex")]
    if x.dtype() == burn::tensor::DType::F32 && conv::supported(conv) {
        if is_flex::<B>() {
            return Ok(conv::host_conv2d(conv, x));
        }
        return conv_grad::try_conv2d(conv, x);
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
