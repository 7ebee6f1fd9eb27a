//! The one error type of the backbone crate.

use std::path::PathBuf;

/// Everything that can go wrong while loading a backbone, encoding or generating.
#[derive(Debug, thiserror::Error)]
pub enum BackboneError {
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    /// The input image does not have the size the backbone was built for.
    #[error(
        "image is {got_width}x{got_height} but the backbone `{backbone}` expects {want_width}x{want_height}"
    )]
    ImageSize {
        backbone: String,
        got_width: u32,
        got_height: u32,
        want_width: u32,
        want_height: u32,
    },
    /// A tensor that feeds a head holds NaN or infinity.
    #[error("{what} contains a non-finite value ({value}) at flat index {index}")]
    NonFinite {
        what: String,
        value: f32,
        index: usize,
    },
    /// A tensor has a shape the receiver cannot work with.
    #[error("{what} has shape {got:?}, expected {expected}")]
    Shape {
        what: String,
        got: Vec<usize>,
        expected: String,
    },
    /// A checkpoint file lacks a tensor the model needs.
    #[error("checkpoint {file}: tensor `{tensor}` is missing")]
    MissingTensor { file: PathBuf, tensor: String },
    /// A checkpoint tensor has the wrong shape.
    #[error(
        "checkpoint {file}: tensor `{tensor}` has shape {got:?}, the model expects {expected:?}"
    )]
    TensorShape {
        file: PathBuf,
        tensor: String,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    /// A checkpoint directory lacks a file the backbone needs.
    #[error("checkpoint directory {dir}: {file} is missing; {hint}")]
    MissingCheckpointFile {
        dir: PathBuf,
        file: String,
        hint: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A JSON or TOML document is malformed or violates the schema.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    /// A configuration value is out of its valid range.
    #[error("invalid configuration: {field} = {value}: {reason}")]
    Config {
        field: String,
        value: String,
        reason: String,
    },
    /// A named thing (head kind, stage, parameter group) is unknown.
    #[error("unknown {what} `{name}`; known: {known}")]
    Unknown {
        what: &'static str,
        name: String,
        known: String,
    },
    /// The model has no component for the requested operation.
    #[error("{0}")]
    Unsupported(String),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, BackboneError>;

impl BackboneError {
    /// Reading or writing `path` failed (for the crates built on this one,
    /// which report the backbone's file and configuration errors as theirs).
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        BackboneError::Io {
            path: path.into(),
            source,
        }
    }

    /// A configuration value out of its valid range.
    pub fn config(field: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        BackboneError::Config {
            field: field.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }
}
