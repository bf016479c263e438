//! The error of both training loops.

use crate::checkpoint::CheckpointError;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Data(#[from] data::error::DataError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Generation(#[from] models::videogen::GenError),
    #[error(transparent)]
    Import(#[from] models::import::ImportError),
    #[error("step {step}: the loss is not finite ({value})")]
    NonFinite { step: u64, value: f64 },
}
