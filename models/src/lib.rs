//! r2e2r networks in burn, generic over `B: Backend`: shared transformer blocks (`nn`), and
//! (in later issues) Metric-VGGT, the multi-view Cosmos DiT and the Wan2.1 VAE. Knows nothing of
//! the data layer.

pub mod diffusion;
pub mod nn;
pub mod vae;
pub mod videogen;
pub mod vggt;
