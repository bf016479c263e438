//! `train recon`: Metric-VGGT hybrid real+sim fine-tuning (the loop lands with its own issue;
//! the config schema and run-folder plumbing are here).

pub mod config;
