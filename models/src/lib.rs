//! r2e2r networks in burn, generic over `B: Backend`: shared blocks and CPU kernels (`nn`),
//! Metric-VGGT (`vggt`), the multi-view Cosmos DiT (`videogen`, with its long-episode
//! generation), the Wan 2.1 VAE (`vae`), flow matching and its sampler (`diffusion`), and the
//! weight import every network shares (`import`). Depends on `data` (episodes and conditions
//! for generation), never on training code. No backend is enabled here: `backend` exists when a
//! binary turns one on through this crate's features.

#[cfg(any(feature = "flex", feature = "wgpu", feature = "cuda", feature = "tch"))]
pub mod backend;
pub mod diffusion;
pub mod import;
pub mod nn;
pub mod policy;
pub mod vae;
pub mod vggt;
pub mod videogen;
