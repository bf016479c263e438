//! Training: the `train recon` (Metric-VGGT) and `train videogen` (multi-view DiT) loops, and
//! what both share and neither owns: checkpoints (`checkpoint`), the `[run]` section, seeded
//! generators and prefetching (`run`), the optimizer and schedules (`optim`), the weight EMA,
//! colour augmentation, training across processes (`dist`), errors, plots and benchmarks. Nothing here is used at inference time:
//! generation lives in `models::videogen`, configs in `data::config`.

pub mod augment;
pub mod bench;
pub mod checkpoint;
pub mod dist;
pub mod ema;
pub mod error;
pub mod graph_join;
pub mod optim;
pub mod plot;
pub mod policy;
pub mod recon;
pub mod run;
pub mod videogen;
