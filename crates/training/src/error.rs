//! The one error type of the training crate.

use std::path::PathBuf;

/// Everything that can go wrong while generating data, training or evaluating.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    /// An image file could not be decoded.
    #[error("{path}: cannot decode image: {message}")]
    Image { path: PathBuf, message: String },
    /// The backbone failed (loading, encoding, generating).
    #[error(transparent)]
    Backbone(#[from] pvla_backbone::BackboneError),
    /// The typed heads failed (readout, loading, saving).
    #[error(transparent)]
    Grounding(#[from] pvla_grounding::GroundingError),
    /// The data set's files do not follow the schema.
    #[error(transparent)]
    Dataset(#[from] pvla_dataset::DatasetError),
    /// A query could not be built from its template.
    #[error(transparent)]
    Query(#[from] pvla_contracts::ContractsError),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, TrainingError>;

impl TrainingError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        pvla_backbone::BackboneError::io(path, source).into()
    }

    pub(crate) fn config(field: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        pvla_backbone::BackboneError::config(field, value, reason).into()
    }
}
