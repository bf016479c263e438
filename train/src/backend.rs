//! The compiled-in backend, picked by cargo feature: `cuda` > `tch` > `wgpu` > `flex` (default).

#[cfg(not(any(feature = "flex", feature = "wgpu", feature = "cuda", feature = "tch")))]
compile_error!("enable one backend feature: flex (default), wgpu, cuda or tch");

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
