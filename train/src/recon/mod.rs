//! `train recon`: Metric-VGGT hybrid real+sim fine-tuning.

pub mod config;
pub mod data;
pub mod eval;
pub mod figure;
pub mod gt;
pub mod loss;
pub mod trainer;
