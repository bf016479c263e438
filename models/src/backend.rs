//! The backend a binary compiled in, picked by this crate's cargo features, which the binaries'
//! own `flex` (default) / `wgpu` / `cuda` / `tch` features turn on: `cuda` > `tch` > `wgpu` >
//! `flex`. The library itself enables none; this module exists only when one is enabled.

#[cfg(feature = "cuda")]
pub type Inner = burn::backend::Cuda;
#[cfg(feature = "cuda")]
pub const NAME: &str = "cuda";

#[cfg(all(feature = "tch", not(feature = "cuda")))]
pub type Inner = burn::backend::LibTorch;
#[cfg(all(feature = "tch", not(feature = "cuda")))]
pub const NAME: &str = "tch";

#[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
pub type Inner = burn::backend::Wgpu;
#[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
pub const NAME: &str = "wgpu";

#[cfg(all(feature = "flex", not(any(feature = "cuda", feature = "tch", feature = "wgpu"))))]
pub type Inner = burn::backend::Flex;
#[cfg(all(feature = "flex", not(any(feature = "cuda", feature = "tch", feature = "wgpu"))))]
pub const NAME: &str = "flex";

pub type Train = burn::backend::Autodiff<Inner>;

/// The default device of backend `B`.
pub fn device<B: burn::prelude::Backend>() -> B::Device {
    Default::default()
}

/// `n` devices of backend `B` for data parallelism: GPUs 0..n on CUDA / WGPU / LibTorch-CUDA;
/// on CPU backends the one CPU device `n` times (the micro-batches then run in parallel threads
/// on it, which is how the equivalence with one device is tested here).
pub fn devices(n: usize) -> Vec<burn::tensor::Device<Train>> {
    let n = n.max(1);
    #[cfg(feature = "cuda")]
    return (0..n).map(|index| burn::backend::cuda::CudaDevice { index }).collect();
    #[cfg(all(feature = "tch", not(feature = "cuda")))]
    return if n == 1 {
        vec![Default::default()]
    } else {
        (0..n).map(burn::backend::libtorch::LibTorchDevice::Cuda).collect()
    };
    #[cfg(all(feature = "wgpu", not(any(feature = "cuda", feature = "tch"))))]
    return if n == 1 {
        vec![Default::default()]
    } else {
        (0..n).map(burn::backend::wgpu::WgpuDevice::DiscreteGpu).collect()
    };
    #[cfg(not(any(feature = "cuda", feature = "tch", feature = "wgpu")))]
    return vec![Default::default(); n];
}
