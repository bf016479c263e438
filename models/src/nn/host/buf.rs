//! Host buffers shared by the CPU kernels: tensors to and from `Vec<f32>`, the worker count,
//! a parallel map, and the pointer wrapper scoped workers write through.

use burn::backend::Flex;
use burn::prelude::*;
use burn::tensor::TensorData;

pub(crate) struct SendPtr(pub(crate) *mut f32);
// SAFETY: the kernels share one output buffer between scoped worker threads, each writing a
// disjoint region; the buffer outlives the scope.
unsafe impl Send for SendPtr {}
// SAFETY: as above (shared by reference between the scoped workers).
unsafe impl Sync for SendPtr {}

/// Host buffers of a tensor (f32, logical order).
pub(crate) fn host_f32<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().into_vec::<f32>().expect("f32 tensor (the dispatch checks the dtype)")
}

pub(crate) fn threads_for(jobs: usize) -> usize {
    std::thread::available_parallelism().map_or(1, |t| t.get()).min(jobs.max(1))
}

/// A Flex tensor primitive from a host buffer.
pub(crate) fn flex_tensor<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> burn::tensor::ops::FloatTensor<Flex> {
    Tensor::<Flex, D>::from_data(TensorData::new(v, shape), &Default::default()).into_primitive().tensor()
}

/// Apply `f` to every element, on all cores.
pub(crate) fn par_map(v: &mut [f32], f: impl Fn(usize, f32) -> f32 + Sync) {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16);
    let chunk = v.len().div_ceil(threads).max(4096);
    let f = &f;
    std::thread::scope(|s| {
        for (ci, part) in v.chunks_mut(chunk).enumerate() {
            s.spawn(move || part.iter_mut().enumerate().for_each(|(i, e)| *e = f(ci * chunk + i, *e)));
        }
    });
}
