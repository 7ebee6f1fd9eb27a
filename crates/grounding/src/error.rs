//! The one error type of the typed-heads crate.

use std::path::PathBuf;

/// Everything that can go wrong while reading out typed heads or loading and saving them.
#[derive(Debug, thiserror::Error)]
pub enum GroundingError {
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A checkpoint holds a tensor the model does not know (a renamed or foreign head).
    #[error("checkpoint {file}: tensor `{tensor}` is not part of the model")]
    UnexpectedTensor { file: PathBuf, tensor: String },
    /// The model has no component for the requested operation (a readout
    /// without the head asked of it).
    #[error("{0}")]
    Unsupported(String),
    /// An observation image that does not hold together (size against bytes).
    #[error("observation: {0}")]
    Observation(#[from] pvla_interface::InterfaceError),
    /// The backbone failed (loading, encoding, generating).
    #[error(transparent)]
    Backbone(#[from] pvla_backbone::BackboneError),
    /// A query could not be built from its template.
    #[error(transparent)]
    Query(#[from] pvla_contracts::ContractsError),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, GroundingError>;

impl GroundingError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        pvla_backbone::BackboneError::io(path, source).into()
    }

    pub(crate) fn config(field: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        pvla_backbone::BackboneError::config(field, value, reason).into()
    }
}
