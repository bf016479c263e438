//! Host buffers of Flex tensors shared by the CPU kernels: tensors to and from `Vec<f32>` and
//! in-place views; the worker helpers (`pool`) are re-exported here.

use burn::backend::Flex;
use burn::prelude::*;
use burn::tensor::ops::{FloatTensor, FloatTensorOps};
use burn::tensor::{TensorData, TensorPrimitive};

pub(crate) use super::pool::{SendPtr, par_chunks, threads_for};

/// `t` as a tensor of backend `T` when `A` is `T`.
pub(crate) fn cast<A: Backend, T: Backend, const D: usize>(t: Tensor<A, D>) -> Result<Tensor<T, D>, Tensor<A, D>> {
    match (Box::new(t) as Box<dyn std::any::Any>).downcast::<Tensor<T, D>>() {
        Ok(t) => Ok(*t),
        Err(t) => Err(*t.downcast::<Tensor<A, D>>().expect("same type")),
    }
}

pub(crate) fn back<T: Backend, B: Backend, const D: usize>(t: Tensor<T, D>) -> Tensor<B, D> {
    cast::<T, B, D>(t).unwrap_or_else(|_| unreachable!("T is B"))
}

/// Host buffers of a tensor (f32, logical order; another float dtype is converted: the bf16
/// paths read their weights through it).
pub(crate) fn host_f32<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().into_vec::<f32>().expect("a float tensor (the dispatch checks the dtype)")
}

/// A read-only view of a Flex tensor's elements as `E` (f32 or bf16): its own storage when the
/// layout is contiguous and of that dtype (no copy: `into_data` copies every buffer into a fresh
/// allocation, 5–8 % of a small recon step), else a copy in logical order (converted from
/// another float dtype). Derefs to the elements, in logical order.
pub(crate) enum View<E> {
    Own(FloatTensor<Flex>),
    Copy(Vec<E>),
}

/// The f32 view every f32 kernel reads.
pub(crate) type HostView = View<f32>;

impl<E: burn::tensor::Element + bytemuck::Pod> View<E> {
    pub(crate) fn of<const D: usize>(p: &FloatTensor<Flex>) -> Self {
        if p.layout().contiguous_offsets().is_some() && p.dtype() == E::dtype() {
            View::Own(p.clone())
        } else if let Some(v) = gather_rows::<E>(p) {
            View::Copy(v)
        } else {
            let t = Tensor::<Flex, D>::from_primitive(TensorPrimitive::Float(p.clone()));
            View::Copy(
                t.into_data().convert::<E>().into_vec::<E>().expect("a float tensor (the dispatch checks the dtype)"),
            )
        }
    }
}

/// A non-contiguous view whose last axis is contiguous (a permuted or sliced activation, as
/// attention's `v`) copied in logical order a row at a time; `None` for any other layout
/// (contiguous ones are borrowed; the rest go through burn's element-wise iterator).
pub(crate) fn gather_rows<E: burn::tensor::Element + bytemuck::Pod>(p: &FloatTensor<Flex>) -> Option<Vec<E>> {
    let l = p.layout();
    let (dims, strides) = (l.shape().to_vec(), l.strides());
    let d = dims.len();
    if p.dtype() != E::dtype()
        || l.contiguous_offsets().is_some()
        || d < 2
        || strides[d - 1] != 1
        || strides.iter().any(|&s| s < 0)
    {
        return None;
    }
    let (row, rows) = (dims[d - 1], dims[..d - 1].iter().product::<usize>());
    let src = p.storage::<E>();
    let mut out = Vec::with_capacity(rows * row);
    for r in 0..rows {
        let (mut rem, mut off) = (r, l.start_offset());
        for a in (0..d - 1).rev() {
            off += (rem % dims[a]) * strides[a] as usize;
            rem /= dims[a];
        }
        out.extend_from_slice(&src[off..off + row]);
    }
    Some(out)
}

impl<E: burn::tensor::Element + bytemuck::Pod> std::ops::Deref for View<E> {
    type Target = [E];
    fn deref(&self) -> &[E] {
        match self {
            View::Own(p) => {
                let (a, b) = p.layout().contiguous_offsets().expect("checked contiguous in View::of");
                &p.storage::<E>()[a..b]
            }
            View::Copy(v) => v,
        }
    }
}

impl<E: burn::tensor::Element + bytemuck::Pod> std::fmt::Debug for View<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "View({} {:?})", self.len(), E::dtype())
    }
}

/// [`HostView`] of a tensor of `B` (Flex: its storage if contiguous; any other backend: a copy).
pub(crate) fn host_view<B: Backend, const D: usize>(t: Tensor<B, D>) -> HostView {
    match cast::<B, Flex, D>(t) {
        Ok(t) => HostView::of::<D>(&t.into_primitive().tensor()),
        Err(t) => HostView::Copy(host_f32(t)),
    }
}

/// A Flex tensor primitive from a host buffer (f32 whatever the default dtype: burn's `from_data`
/// would convert to it, one element at a time).
pub(crate) fn flex_tensor<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> burn::tensor::ops::FloatTensor<Flex> {
    Flex::float_from_data(TensorData::new(v, shape), &Default::default())
}

/// GFLOP/s of the GEMM crate called directly on host buffers for `[m, k]·[k, n]` into a
/// preallocated output (the GEMM alone: the best of 7 after a warm-up; `train bench --what gemm`
/// prints it beside the backend's matmul and the layers' `host::linear`).
pub(crate) fn direct_gemm_gflops(m: usize, k: usize, n: usize) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.1 - 0.6).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
    let mut c = vec![0f32; m * n];
    gemm_gflops_best_of_7((m, k, n), || {
        // SAFETY: a is m×k, b is k×n and c is m×n, all row-major and alive for the call.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(0),
            )
        };
        std::hint::black_box(&c);
    })
}

/// GFLOP/s of an `[m, k]·[k, n]` product computed by `run`: the best of 7 timed calls after a
/// warm-up one.
pub(crate) fn gemm_gflops_best_of_7((m, k, n): (usize, usize, usize), mut run: impl FnMut()) -> f64 {
    let mut timed = || {
        let t = std::time::Instant::now();
        run();
        t.elapsed().as_secs_f64()
    };
    timed();
    let best = (0..7).map(|_| timed()).fold(f64::INFINITY, f64::min);
    2.0 * (m * k * n) as f64 / best / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_read_in_logical_order_and_borrow_only_contiguous_storage() {
        let dev = Default::default();
        let t =
            Tensor::<Flex, 2>::from_data(TensorData::new((0..12).map(|i| i as f32).collect::<Vec<_>>(), [3, 4]), &dev);
        // Whole, a contiguous slice at offset 4, and a strided transpose.
        for (x, borrowed) in [(t.clone(), true), (t.clone().slice([1..3, 0..4]), true), (t.transpose(), false)] {
            let want = x.clone().into_data().into_vec::<f32>().expect("f32");
            let v = host_view(x);
            assert_eq!(&*v, &want[..]);
            assert_eq!(matches!(v, HostView::Own(_)), borrowed, "{v:?}");
        }
    }
}
