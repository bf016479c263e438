//! `x·W + b` on the tch backends, one op on `LibTorch` and one node on `Autodiff<LibTorch>`
//! (burn's path is a matmul node, a broadcast add node and their backward ops), with
//! `dx = g·Wᵀ`, `dW = xᵀ·g`, `db = Σ_rows g`.
//!
//! The GEMMs run on libtorch's `addmm`/`mm` or, for f32 CPU tensors, on the gemm crate (the
//! one Flex uses) reading libtorch's buffers in place through their strides and writing a
//! fresh libtorch tensor: whichever is faster here, timed once per process on a VGGT block
//! shape (`gemm_choice`). On the 2-core AMD EPYC (Zen 5) machines of this project libtorch's
//! MKL `sgemm` runs at ~235 GFLOP/s (42 % of the FP32 peak) and the gemm crate at ~480; on a
//! CPU where MKL is faster, libtorch's stays. `R2E_TCH_GEMM=libtorch|crate` overrides.

use super::{AD, T, Tch, cast, which};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;
use std::sync::OnceLock;
use tch::{Device, Kind};

/// Which GEMM the f32 CPU linears use, with the two measured rates (GFLOP/s; 0 when forced).
#[derive(Clone, Copy, Debug)]
pub struct GemmChoice {
    pub crate_gemm: bool,
    pub libtorch_gflops: f64,
    pub crate_gflops: f64,
}

/// Decided on first use: `R2E_TCH_GEMM`, else a timing of both on `[1024, 384]·[384, 1152]`.
pub fn gemm_choice() -> GemmChoice {
    static CHOICE: OnceLock<GemmChoice> = OnceLock::new();
    *CHOICE.get_or_init(|| match std::env::var("R2E_TCH_GEMM").as_deref() {
        Ok("libtorch") => GemmChoice { crate_gemm: false, libtorch_gflops: 0.0, crate_gflops: 0.0 },
        Ok("crate") => GemmChoice { crate_gemm: true, libtorch_gflops: 0.0, crate_gflops: 0.0 },
        _ => {
            let (m, k, n) = (1024, 384, 1152);
            let a = tch::Tensor::randn([m, k], (Kind::Float, Device::Cpu));
            let b = tch::Tensor::randn([k, n], (Kind::Float, Device::Cpu));
            let rate = |f: &dyn Fn() -> tch::Tensor| {
                let _ = f();
                let best = (0..5)
                    .map(|_| {
                        let t = std::time::Instant::now();
                        let _ = f();
                        t.elapsed().as_secs_f64()
                    })
                    .fold(f64::INFINITY, f64::min);
                2.0 * (m * k * n) as f64 / best / 1e9
            };
            let libtorch_gflops = rate(&|| a.mm(&b));
            let crate_gflops = rate(&|| crate_mm(&a, &b, None));
            GemmChoice { crate_gemm: crate_gflops > libtorch_gflops, libtorch_gflops, crate_gflops }
        }
    })
}

fn on_crate(ts: &[&tch::Tensor]) -> bool {
    ts.iter().all(|t| t.kind() == Kind::Float && t.device() == Device::Cpu) && gemm_choice().crate_gemm
}

/// `a·b (+ bias)` for 2-D `a` `[m, k]`, `b` `[k, n]` (any strides), bias `[n]`.
fn mm(a: &tch::Tensor, b: &tch::Tensor, bias: Option<&tch::Tensor>) -> tch::Tensor {
    let mut all = vec![a, b];
    all.extend(bias);
    if on_crate(&all) {
        return crate_mm(a, b, bias);
    }
    match bias {
        Some(bias) => bias.addmm(a, b),
        None => a.mm(b),
    }
}

/// The gemm crate on libtorch's buffers: f32, CPU; the output is a new contiguous tensor.
pub(super) fn crate_mm(a: &tch::Tensor, b: &tch::Tensor, bias: Option<&tch::Tensor>) -> tch::Tensor {
    let (m, k) = (a.size()[0], a.size()[1]);
    let n = b.size()[1];
    assert_eq!(b.size()[0], k, "linear: a [{m}, {k}] · b {:?}", b.size());
    let out = match bias {
        // `repeat` always allocates, so the GEMM never writes into the bias itself.
        Some(bias) => bias.reshape([1, n]).repeat([m, 1]),
        None if k == 0 => tch::Tensor::zeros([m, n], (Kind::Float, Device::Cpu)),
        // Written whole by the GEMM (which then does not read it): no zero fill, which was
        // ~17 % of the linear backward's time on the tiny VGGT (its GEMMs take no bias).
        None => tch::Tensor::empty([m, n], (Kind::Float, Device::Cpu)),
    };
    if m == 0 || n == 0 || k == 0 {
        return out;
    }
    let (sa, sb) = (a.stride(), b.stride());
    let (mu, nu, ku) = (m as usize, n as usize, k as usize);
    let par = if mu * nu * ku < 192 * 192 * 192 { gemm::Parallelism::None } else { gemm::Parallelism::Rayon(0) };
    // SAFETY: a, b and out are live f32 CPU tensors of the sizes and strides read above (out
    // contiguous [m, n], written only here); the GEMM reads a and b through their strides.
    unsafe {
        gemm::gemm(
            mu,
            nu,
            ku,
            out.data_ptr() as *mut f32,
            1,
            n as isize,
            bias.is_some(),
            a.data_ptr() as *const f32,
            sa[1] as isize,
            sa[0] as isize,
            b.data_ptr() as *const f32,
            sb[1] as isize,
            sb[0] as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
    out
}

/// `(x, w, b)` handed back when `B` is neither tch backend or the tensors are not float.
pub(crate) type Inputs<B> = (Tensor<B, 2>, Tensor<B, 2>, Option<Tensor<B, 1>>);

/// `x` `[rows, in]` · `w` `[in, out]` + `b` `[out]`.
pub(crate) fn linear<B: Backend>(
    x: Tensor<B, 2>,
    w: Tensor<B, 2>,
    b: Option<Tensor<B, 1>>,
) -> Result<Tensor<B, 2>, Inputs<B>> {
    let same = x.dtype() == w.dtype() && b.as_ref().is_none_or(|b| b.dtype() == x.dtype());
    let (Some(kind), true, true) = (which::<B>(), same, super::all_float(&[&x, &w])) else {
        return Err((x, w, b));
    };
    let (x, w) = (x.into_primitive().tensor(), w.into_primitive().tensor());
    let b = b.map(|b| b.into_primitive().tensor());
    let out: FloatTensor<B> = match kind {
        Tch::Plain => {
            let p = |t: FloatTensor<B>| cast::<FloatTensor<B>, TchTensor>(t).expect("B is LibTorch").tensor;
            let (x, w, b) = (p(x), p(w), b.map(p));
            let _guard = tch::no_grad_guard();
            cast(TchTensor::new(mm(&x, &w, b.as_ref()))).expect("B is LibTorch")
        }
        Tch::Autodiff => {
            let p = |t: FloatTensor<B>| cast::<FloatTensor<B>, FloatTensor<AD>>(t).expect("B is AD");
            cast(linear_ad(p(x), p(w), b.map(p))).expect("B is Autodiff<LibTorch>")
        }
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}

/// What the backward needs: x (for dW) and W (for dx), each only when the other is tracked.
#[derive(Clone, Debug)]
struct Saved {
    x: Option<TchTensor>,
    w: Option<TchTensor>,
}

#[derive(Debug)]
struct LinearBackward;

impl<const N: usize> Backward<T, N> for LinearBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let g = grads.consume::<T>(&ops.node).tensor;
        let _guard = tch::no_grad_guard();
        let [px, pw, pb] = std::array::from_fn(|i| ops.parents.get(i).cloned().flatten());
        if let (Some(node), Some(w)) = (px, &ops.state.w) {
            grads.register::<T>(node.id, TchTensor::new(mm(&g, &w.tensor.tr(), None)));
        }
        if let (Some(node), Some(x)) = (pw, &ops.state.x) {
            grads.register::<T>(node.id, TchTensor::new(mm(&x.tensor.tr(), &g, None)));
        }
        if let Some(node) = pb {
            grads.register::<T>(node.id, TchTensor::new(g.sum_dim_intlist([0i64].as_slice(), false, g.kind())));
        }
    }
}

fn linear_ad(x: FloatTensor<AD>, w: FloatTensor<AD>, b: Option<FloatTensor<AD>>) -> FloatTensor<AD> {
    let forward = |x: &TchTensor, w: &TchTensor, b: Option<&TchTensor>| {
        let _guard = tch::no_grad_guard();
        TchTensor::new(mm(&x.tensor, &w.tensor, b.map(|b| &b.tensor)))
    };
    let saved =
        || Saved { x: w.is_tracked().then(|| x.primitive.clone()), w: x.is_tracked().then(|| w.primitive.clone()) };
    match b {
        Some(b) => match LinearBackward
            .prepare::<NoCheckpointing>([x.node.clone(), w.node.clone(), b.node.clone()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish(saved(), forward(&x.primitive, &w.primitive, Some(&b.primitive))),
            OpsKind::UnTracked(prep) => prep.finish(forward(&x.primitive, &w.primitive, Some(&b.primitive))),
        },
        None => {
            match LinearBackward.prepare::<NoCheckpointing>([x.node.clone(), w.node.clone()]).compute_bound().stateful()
            {
                OpsKind::Tracked(prep) => prep.finish(saved(), forward(&x.primitive, &w.primitive, None)),
                OpsKind::UnTracked(prep) => prep.finish(forward(&x.primitive, &w.primitive, None)),
            }
        }
    }
}
