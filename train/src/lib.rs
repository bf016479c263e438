//! Training-side plumbing shared by the `train` and `infer` binaries: experiment configs
//! (TOML with `extends`), the backend selection, run folders and benchmarks.

pub mod backend;
pub mod bench;
pub mod config;
pub mod ema;
pub mod optim;
pub mod plot;
pub mod recon;
pub mod run;
pub mod videogen;
