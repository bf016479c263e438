//! libtorch paths for the `tch` backend: `LibTorch` (inference) and `Autodiff<LibTorch>`
//! (training).
//!
//! burn 0.21's autodiff writes LayerNorm, attention and the models' elementwise chains (q/k
//! norm + RoPE, adaLN modulation, gated residuals) out as chains of small ops, each a libtorch
//! call plus a node of burn's graph with its own backward ops. On the small configs that
//! bookkeeping, not arithmetic, set the tch forward+backward at 1.6–1.8× PyTorch's. Here:
//!
//! - `graph`: a computation written in libtorch ops becomes one node of burn's graph; its
//!   backward is libtorch's autograd engine on that sub-graph (PyTorch's own derivatives, in
//!   C++), given burn's incoming gradient.
//! - `sdpa`: attention through libtorch's `scaled_dot_product_attention` and its backward, or
//!   (`host_sdpa`, f32 on the CPU when the gemm crate runs the linears) through the host
//!   kernels Flex uses, whose GEMMs are that crate's.
//! - `linear`: `x·W + b` with an explicit backward, its GEMMs either libtorch's or the gemm
//!   crate's, whichever this machine runs faster (measured once per process, `R2E_TCH_GEMM`
//!   overrides): on the AMD EPYC machines here libtorch's MKL `sgemm` reaches ~42 % of the FP32
//!   peak and the gemm crate 80–90 %.
//! - `norm`: LayerNorm and VGGT's q/k LayerNorm + 2-D RoPE on the host kernels Flex runs (f32 on
//!   the CPU), one node whose backward is the kernel, where a `Graph` node pays an engine run.
//! - `conv`: 2-D convolutions (and transposed ones, optionally followed by a ReLU in the same
//!   node), their backward ATen's `convolution_backward` called directly (`csrc/tch_conv.cpp`),
//!   no engine run; few-channel f32 CPU ones on the host kernels (`nn::host::conv_cols`).
//! - `conv_tail`: the DPT heads' `conv1x1(relu(conv3x3(x)))` as one node on the host tail
//!   kernels (`nn::host::conv_tail`), forward and backward one band of rows at a time.
//! - `unary`: ReLU, whose backward is one libtorch kernel called directly (no engine, no root
//!   product), and the bilinear resize, on the host kernels Flex runs for f32 CPU tensors.
//! - `ops`: what `nn::host`'s entry points call on these two backends.
//!
//! Every path is chosen by a `TypeId` comparison and takes its tensors by a safe `Any`
//! downcast, so model code stays generic over `B: Backend`; on other backends the inputs come
//! back unchanged.

mod conv;
#[cfg(target_arch = "x86_64")]
mod conv_tail;
#[cfg(test)]
mod conv_tests;
mod graph;
mod host_sdpa;
mod linear;
mod norm;
pub(crate) mod ops;
mod sdpa;
#[cfg(test)]
mod tests;
mod unary;

pub(crate) use graph::Graph;
pub(crate) use linear::linear;

/// The GEMM choice of `linear`, in words.
pub(crate) fn gemm_note() -> String {
    let c = linear::gemm_choice();
    let rates = if c.libtorch_gflops > 0.0 {
        format!(" (timed at start: libtorch {:.0}, gemm crate {:.0} GFLOP/s)", c.libtorch_gflops, c.crate_gflops)
    } else {
        " (set by R2E_TCH_GEMM)".into()
    };
    let name = if c.crate_gemm { "the gemm crate" } else { "libtorch" };
    format!("f32 CPU linear layers on {name}{rates}")
}
pub(crate) use sdpa::try_sdpa;

use burn::backend::{Autodiff, LibTorch};
use burn::prelude::*;
use std::any::{Any, TypeId};

type T = LibTorch;
type AD = Autodiff<T>;

/// Which of the two tch backends `B` is, if either.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Tch {
    Plain,
    Autodiff,
}

pub(crate) fn which<B: Backend>() -> Option<Tch> {
    let id = TypeId::of::<B>();
    if id == TypeId::of::<T>() {
        Some(Tch::Plain)
    } else if id == TypeId::of::<AD>() {
        Some(Tch::Autodiff)
    } else {
        None
    }
}

/// `x` as a value of type `Y` when it is one (a safe `Any` downcast); otherwise handed back.
pub(crate) fn cast<X: 'static, Y: 'static>(x: X) -> Result<Y, X> {
    match (Box::new(x) as Box<dyn Any>).downcast::<Y>() {
        Ok(y) => Ok(*y),
        Err(x) => Err(*x.downcast::<X>().expect("the value just boxed")),
    }
}

/// A new contiguous f32 CPU tensor of `shape`, its elements written by `fill` (all of them).
pub(crate) fn host_tensor(shape: &[i64], fill: impl FnOnce(&mut [f32])) -> tch::Tensor {
    let t = tch::Tensor::empty(shape, (tch::Kind::Float, tch::Device::Cpu));
    // SAFETY: `t` is fresh, contiguous, f32 on the CPU, of `numel` elements, and nothing else
    // refers to its buffer while `fill` writes it.
    fill(unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()) });
    t
}

/// Whether every tensor is f32, bf16 or f16 (what libtorch's kernels and ours here take).
pub(crate) fn all_float<B: Backend, const D: usize>(ts: &[&Tensor<B, D>]) -> bool {
    use burn::tensor::DType;
    ts.iter().all(|t| matches!(t.dtype(), DType::F32 | DType::BF16 | DType::F16))
}
