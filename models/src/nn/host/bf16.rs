//! bf16 on Flex (inference, no autodiff): the linear layers, attention and 3×3/1×1
//! convolutions through the AVX-512 BF16 GEMM (`gemm_bf16`, `attention_bf16`, `conv_bf16`)
//! where the CPU has it; every other host kernel (and those three without it) on f32 copies of
//! its bf16 inputs with the result rounded back to bf16 (their loops are f32-only; the copies
//! are one pass over memory, small beside the GEMMs). Before this, a bf16 model on Flex ran
//! burn's own bf16 ops, which convert to f32 inside each op without the host kernels, and was
//! 2.6× slower than f32 (docs/benchmarks.md, 2026-12-24).

use super::buf::View;
use burn::backend::Flex;
use burn::prelude::*;
use burn::tensor::ops::FloatTensorOps;
use burn::tensor::{DType, FloatDType, TensorData, TensorPrimitive, bf16};
use rayon::prelude::*;

/// Whether `B` is Flex and every tensor is bf16.
pub(crate) fn flex_bf16<B: Backend, const D: usize>(t: &[&Tensor<B, D>]) -> bool {
    super::is_flex::<B>() && t.iter().all(|t| t.dtype() == DType::BF16)
}

/// `f` on an f32 copy of `x`, its result rounded to bf16.
pub(crate) fn via_f32<B: Backend, const D: usize, const E: usize>(
    x: Tensor<B, D>,
    f: impl FnOnce(Tensor<B, D>) -> Tensor<B, E>,
) -> Tensor<B, E> {
    to_bf16(f(to_f32(x)))
}

/// Elements per parallel task: an even share of the cores, at least 16 Ki.
fn per_task(n: usize) -> usize {
    n.div_ceil(rayon::current_num_threads().clamp(1, 16)).max(1 << 14)
}

/// bf16 → f32 (exact: the bf16 bits are the f32's upper half), on all cores. Burn's cast does
/// this one element at a time on one thread, and its outputs' fresh pages made the casts around
/// the f32 kernels half of a `vggt_1b` bf16 forward.
pub(crate) fn to_f32<B: Backend, const D: usize>(t: Tensor<B, D>) -> Tensor<B, D> {
    let t = match super::buf::cast::<B, Flex, D>(t) {
        Ok(t) if t.dtype() == DType::BF16 => t,
        Ok(t) => return super::buf::back(t.cast(FloatDType::F32)),
        Err(t) => return t.cast(FloatDType::F32),
    };
    let dims = t.dims();
    let src = view(t);
    let mut out = vec![0f32; src.len()];
    let per = per_task(out.len());
    out.par_chunks_mut(per).zip(src.par_chunks(per)).for_each(|(o, s)| widen(s, o));
    super::buf::back(Tensor::<Flex, D>::from_primitive(TensorPrimitive::Float(super::buf::flex_tensor(out, dims))))
}

/// f32 → bf16, rounding to nearest even, on all cores (as `to_f32`).
pub(crate) fn to_bf16<B: Backend, const D: usize>(t: Tensor<B, D>) -> Tensor<B, D> {
    let t = match super::buf::cast::<B, Flex, D>(t) {
        Ok(t) if t.dtype() == DType::F32 => t,
        Ok(t) => return super::buf::back(t.cast(FloatDType::BF16)),
        Err(t) => return t.cast(FloatDType::BF16),
    };
    let dims = t.dims();
    let src = super::buf::HostView::of::<D>(&t.into_primitive().tensor());
    let mut out = vec![bf16::ZERO; src.len()];
    let per = per_task(out.len());
    out.par_chunks_mut(per).zip(src.par_chunks(per)).for_each(|(o, s)| narrow(s, o));
    super::buf::back(bf16_tensor(out, dims))
}

fn bf16_tensor<const D: usize>(v: Vec<bf16>, dims: [usize; D]) -> Tensor<Flex, D> {
    Tensor::from_primitive(TensorPrimitive::Float(Flex::float_from_data(TensorData::new(v, dims), &Default::default())))
}

fn widen(src: &[bf16], dst: &mut [f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = f32::from_bits((s.to_bits() as u32) << 16);
    }
}

/// f32 → bf16 rounding to nearest even, NaN kept quiet (half's `bf16::from_f32`, written
/// without branches so that loops over it vectorise).
#[inline(always)]
pub(crate) fn round(s: f32) -> bf16 {
    let b = s.to_bits();
    let r = (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16;
    bf16::from_bits(if s.is_nan() { ((b >> 16) as u16) | 0x0040 } else { r })
}

fn narrow(src: &[f32], dst: &mut [bf16]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = round(s);
    }
}

/// Exact GELU of a bf16 tensor on Flex: each chunk widened, `gelu_slice`, rounded back.
pub(crate) fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let x = super::buf::cast::<B, Flex, D>(x).expect("the dispatch checks B is Flex");
    let dims = x.dims();
    let src = view(x);
    let mut out = vec![bf16::ZERO; src.len()];
    out.par_chunks_mut(4096).zip(src.par_chunks(4096)).for_each(|(o, s)| {
        let mut f = [0f32; 4096];
        let f = &mut f[..s.len()];
        widen(s, f);
        super::gelu::gelu_slice(f);
        narrow(f, o);
    });
    super::buf::back(bf16_tensor(out, dims))
}

/// The elements of a bf16 Flex tensor in logical order (its storage when contiguous).
fn view<const D: usize>(t: Tensor<Flex, D>) -> View<bf16> {
    View::of::<D>(&t.into_primitive().tensor())
}

/// `x·w + b` with bf16 `x` `[m, k]`, `w` `[k, n]`, `b` `[n]` on Flex: the AVX-512 BF16 GEMM
/// where the CPU has it and `k` is even, else the f32 host GEMM on converted copies.
pub(crate) fn linear(x: Tensor<Flex, 2>, w: Tensor<Flex, 2>, b: Option<Tensor<Flex, 1>>) -> Tensor<Flex, 2> {
    let ([m, k], n) = (x.dims(), w.dims()[1]);
    #[cfg(target_arch = "x86_64")]
    if super::gemm_bf16::available() && k.is_multiple_of(2) {
        let bias = b.map(|b| b.cast(FloatDType::F32).into_data().into_vec::<f32>().expect("f32 bias"));
        let y = super::gemm_bf16::linear(&view(x), &view(w), bias.as_deref(), (m, k, n)).expect("available and k even");
        return bf16_tensor(y, [m, n]);
    }
    to_bf16(super::linear::linear_flex(to_f32(x), to_f32(w), b.map(to_f32)))
}

/// Attention with bf16 `q`, `k` `[B, H, N, D]`, `v` `[B, H, M, Dv]` on Flex → `[B, N, H·Dv]`:
/// `attention_bf16` where the CPU has AVX-512 BF16 and `D` is even, else the f32 kernel on
/// converted copies.
pub(crate) fn sdpa<B: Backend>(q: Tensor<B, 4>, k: Tensor<B, 4>, v: Tensor<B, 4>) -> Tensor<B, 3> {
    #[cfg(target_arch = "x86_64")]
    if super::gemm_bf16::available() && q.dims()[3].is_multiple_of(2) {
        let z = super::attention::Dims::of(&q, &k, &v);
        let view = |t: Tensor<B, 4>| view(super::buf::cast::<B, Flex, 4>(t).expect("the dispatch checks B is Flex"));
        let (qv, kv, vv) = (view(q), view(k), view(v));
        let y = super::attention_bf16::sdpa(&qv, &kv, &vv, z).expect("available and D even");
        return super::buf::back(bf16_tensor(y, [z.b, z.n, z.h * z.dv]));
    }
    via_f32(q, |q| super::attention::host_sdpa(q, to_f32(k), to_f32(v)))
}

/// `conv.forward(x)` for a supported (`conv::supported`) convolution with bf16 `x` on Flex:
/// `conv_bf16` where the CPU has AVX-512 BF16, else the f32 kernel on a converted copy.
pub(crate) fn conv2d<B: Backend>(conv: &burn::nn::conv::Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    #[cfg(target_arch = "x86_64")]
    if super::gemm_bf16::available() {
        let [n, cin, h, w] = x.dims();
        let weight = conv.weight.val(); // [Cout, Cin, k, k]
        let (cout, kk) = (weight.dims()[0], weight.dims()[2]);
        let flex = |t| super::buf::cast::<B, Flex, 4>(t).expect("the dispatch checks B is Flex");
        // Per tap [Cin, Cout], taps outermost.
        let wt = view(flex(to_bf16(weight.permute([2, 3, 1, 0]))));
        let bias = conv.bias.as_ref().map(|b| super::buf::host_f32(b.val()));
        if let Some(y) = super::conv_bf16::conv(&view(flex(x.clone())), &wt, bias.as_deref(), [n, cin, cout, h, w], kk)
        {
            return super::buf::back(bf16_tensor(y, [n, cout, h, w]));
        }
    }
    via_f32(x, |x| super::conv::host_conv2d(conv, x))
}

/// GFLOP/s of [`linear`] on `[m, k]·[k, n]` bf16 tensors (best of 7 after a warm-up).
pub(crate) fn linear_gflops(m: usize, k: usize, n: usize) -> f64 {
    let dev = Default::default();
    let make = |r: usize, c: usize| {
        let v: Vec<bf16> = (0..r * c).map(|i| bf16::from_f32((i % 13) as f32 * 0.1 - 0.6)).collect();
        bf16_tensor(v, [r, c])
    };
    let (x, w) = (make(m, k), make(k, n));
    let b = Tensor::<Flex, 1>::zeros([n], (&dev, DType::BF16));
    super::buf::gemm_gflops_best_of_7((m, k, n), || {
        std::hint::black_box(linear(x.clone(), w.clone(), Some(b.clone())));
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_equals_half_on_ties_specials_and_subnormals() {
        let specials =
            [0.0f32, -0.0, 1.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, f32::MAX, f32::MIN_POSITIVE, 1e-40];
        // Ties at both parities of the kept bit, their neighbours, and a sweep of bit patterns.
        let ties = [0x3f80_8000u32, 0x3f81_8000, 0x3f80_7fff, 0x3f80_8001, 0x7f7f_ffff, 0x0000_8000, 0x8001_8000];
        let sweep = (0..1u64 << 32).step_by(65_537).map(|b| b as u32);
        for b in specials.iter().map(|f| f.to_bits()).chain(ties).chain(sweep) {
            let x = f32::from_bits(b);
            let (got, want) = (round(x), bf16::from_f32(x));
            match x.is_nan() {
                true => assert!(got.is_nan(), "{b:#010x}: NaN became {got}"),
                false => assert_eq!(got.to_bits(), want.to_bits(), "{b:#010x}"),
            }
        }
    }

    #[test]
    fn conversions_and_row_gathers_equal_burns_in_logical_order() {
        let dev = Default::default();
        let v: Vec<f32> = (0..2 * 3 * 4 * 6).map(|i| (i as f32 - 70.0) * 0.37).collect();
        let t = Tensor::<Flex, 4>::from_data(TensorData::new(v, [2, 3, 4, 6]), (&dev, DType::F32));
        // Contiguous, permuted with a contiguous last axis (gathered by rows), and a transposed
        // last axis (burn's iterator).
        for x in [t.clone(), t.clone().permute([0, 2, 1, 3]), t.clone().swap_dims(2, 3)] {
            let want = x.clone().cast(FloatDType::BF16).into_data().into_vec::<bf16>().unwrap();
            let b = to_bf16(x.clone());
            assert_eq!((b.dtype(), b.dims()), (DType::BF16, x.dims()));
            assert_eq!(b.clone().into_data().into_vec::<bf16>().unwrap(), want);
            // bf16 → f32 is exact, from a permuted bf16 view too.
            let bp = b.clone().permute([3, 1, 2, 0]);
            let back = to_f32(bp.clone()).into_data().into_vec::<f32>().unwrap();
            assert_eq!(back, bp.cast(FloatDType::F32).into_data().into_vec::<f32>().unwrap());
            let f32_rows = super::super::buf::HostView::of::<4>(&x.clone().into_primitive().tensor());
            assert_eq!(&*f32_rows, &x.into_data().into_vec::<f32>().unwrap()[..]);
        }
    }
}
