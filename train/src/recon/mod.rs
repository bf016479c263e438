//! `train recon`: Metric-VGGT hybrid real+sim fine-tuning.

pub mod config;
pub mod gt;
pub mod loss;
