//! Data generation: reconstruction of source demonstrations (`recon`) and depth-reliable spatial
//! editing (`infer edit`): from one source demo, new object layouts, feasible trajectories, robot
//! pose correction and the depth / Canny / ray / action conditions of video generation.
//!
//! Pipeline, one module per step: `source` (load a demo with depth) → `cloud` (points per frame
//! and view) → `segment` (table plane, objects, arm removal) → `segments` (motion/skill parsing)
//! → `layout` (sampling with feasibility checks) → `plan` (motion and skill segments, IK) →
//! `compose` (edited clouds and depth per output frame, with `background`, `depthops`, `raster`)
//! → `conditions` (Canny, rays, action maps) → `output` (the authors' demo folder). `eval`
//! scores edited synthetic demos against re-rendered ground truth. `dataset` is what `infer run`
//! writes of each generated demo: the AgiBot-World layout, the manifest, the LeRobot datasets.

pub mod annotate;
pub mod background;
pub mod cloud;
pub mod collision;
pub mod compose;
/// The conditions of video generation live in `data` (shared with `train videogen`).
pub use data::conditions;
pub mod config;
pub mod dataset;
pub mod depthops;
pub mod eval;
pub mod layout;
pub mod npz;
pub mod output;
pub mod pipeline;
pub mod plan;
pub mod plane;
pub mod project;
pub mod raster;
pub mod recon;
pub mod robot;
pub mod segment;
pub mod segments;
pub mod source;
pub mod texture;
pub mod videogen;

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EditError {
    #[error(transparent)]
    Data(#[from] data::error::DataError),
    #[error("config: {0}")]
    Config(String),
    #[error("{path}: mesh: {msg}", path = .0.display(), msg = .1)]
    Mesh(PathBuf, String),
    #[error("{path}: {msg}", path = .0.display(), msg = .1)]
    Input(PathBuf, String),
    #[error("{0}")]
    Failed(String),
}

pub type Result<T> = std::result::Result<T, EditError>;
