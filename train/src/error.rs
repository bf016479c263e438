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
    /// Training across processes: a rank, the rendezvous or an all-reduce failed.
    #[error("distributed training: {0}")]
    Dist(String),
    #[error("step {step}: the loss is not finite ({value})")]
    NonFinite { step: u64, value: f64 },
}
