//! Metric-VGGT (VGGT-1B architecture) in burn. Field names follow the upstream `state_dict`
//! (`aggregator.patch_embed.blocks.0.attn.qkv`, …) so weights load through a tiny remap.

pub mod aggregator;
pub mod camera_head;
pub mod config;
pub mod dino;
pub mod dpt_head;
pub mod import;
pub mod keys;
pub mod model;
pub mod pose;
pub mod reference;

pub use aggregator::Aggregator;
pub use camera_head::{CameraHead, CameraHeadConfig};
pub use config::{AggregatorConfig, DinoConfig};
pub use dino::Dino;
pub use dpt_head::{DptHead, DptHeadConfig};
pub use model::{Vggt, VggtConfig, VggtOutput};
