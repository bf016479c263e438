//! The multi-view Cosmos-Predict2 / GE-Sim video DiT (`model`, `dit`, `embed`, `rope`), its
//! weight import, what a trained model is (`spec`: its `[model]` section, DiT configuration,
//! codec and prompt), loading a trained run (`load`) and long-episode generation chunk by
//! chunk (`generate`), which `infer videogen` and the training loop's validation both run.

pub mod checkpoint;
pub mod dit;
pub mod embed;
pub mod generate;
pub mod import;
pub mod load;
pub mod model;
pub mod rope;
pub mod spec;

/// Errors of loading a trained model and generating with it.
#[derive(Debug, thiserror::Error)]
pub enum GenError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Data(#[from] data::DataError),
    #[error(transparent)]
    Import(#[from] crate::import::ImportError),
}
