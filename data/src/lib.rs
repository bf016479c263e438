//! r2e2r data layer: the AgiBot-World raw release and AgiBot-DigitalWorld readers, the
//! Metric-VGGT frame-folder format, and the synthetic tabletop world that writes episodes in the
//! released layout with ground truth. Knows nothing of the networks (`models`).

pub mod agibot;
pub mod atomic;
pub mod camera;
pub mod conditions;
pub mod config;
pub mod crop;
pub mod depth;
pub mod digital_world;
pub mod error;
pub mod frames;
pub mod geom;
pub mod h5;
pub mod index;
pub mod lerobot;
pub mod metrics;
pub mod npy;
pub mod plot;
pub mod proprio;
pub mod robot;
pub mod synth;
pub mod task_info;
pub mod torch_pt;
pub mod transform;
pub mod vgep;
pub mod video;

pub use error::{DataError, Result};
