//! Errors of the data layer. Every variant names the file (and, where there is one, the field)
//! so that a user holding thousands of episodes can find the broken one.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: invalid JSON: {source}", path.display())]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{}: missing field `{field}`", path.display())]
    MissingField { path: PathBuf, field: String },
    #[error("{}: HDF5 error at `{field}`: {msg}", path.display())]
    Hdf5 { path: PathBuf, field: String, msg: String },
    #[error("{}: field `{field}` has shape {got:?}, expected {expected}", path.display())]
    Shape { path: PathBuf, field: String, expected: String, got: Vec<usize> },
    #[error("{}: `{field}` has {got} frames but {reference} has {expected}", path.display())]
    LengthMismatch { path: PathBuf, field: String, got: usize, reference: String, expected: usize },
    #[error("{}: field `{field}` holds a non-finite value (NaN or inf) at element {index}", path.display())]
    NonFinite { path: PathBuf, field: String, index: usize },
    #[error("{}: video: {msg}", path.display())]
    Video { path: PathBuf, msg: String },
    #[error("{}: image: {msg}", path.display())]
    Image { path: PathBuf, msg: String },
    #[error("{}: {msg}", path.display())]
    Invalid { path: PathBuf, msg: String },
}

pub type Result<T> = std::result::Result<T, DataError>;

impl DataError {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        DataError::Io { path: path.as_ref().to_path_buf(), source }
    }
    pub fn invalid(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        DataError::Invalid { path: path.as_ref().to_path_buf(), msg: msg.into() }
    }
    pub fn missing(path: impl AsRef<Path>, field: impl Into<String>) -> Self {
        DataError::MissingField { path: path.as_ref().to_path_buf(), field: field.into() }
    }
    pub fn hdf5(path: impl AsRef<Path>, field: impl Into<String>, msg: impl ToString) -> Self {
        DataError::Hdf5 { path: path.as_ref().to_path_buf(), field: field.into(), msg: msg.to_string() }
    }
    pub fn video(path: impl AsRef<Path>, msg: impl ToString) -> Self {
        DataError::Video { path: path.as_ref().to_path_buf(), msg: msg.to_string() }
    }
    pub fn image(path: impl AsRef<Path>, msg: impl ToString) -> Self {
        DataError::Image { path: path.as_ref().to_path_buf(), msg: msg.to_string() }
    }
}

/// Fail with [`DataError::NonFinite`] at the first NaN/inf of `values`.
pub fn check_finite(path: &Path, field: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(DataError::NonFinite { path: path.to_path_buf(), field: field.into(), index }),
        None => Ok(()),
    }
}
