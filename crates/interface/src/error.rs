//! The error type of this crate: boundary data that does not hold together.

/// Boundary data that is inconsistent; the message names the field and values.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InterfaceError {
    /// An image whose buffer does not match its size, or a resize to zero.
    #[error("invalid image: {0}")]
    Image(String),
    /// A command that cannot be carried out as given (ragged rows, a
    /// non-finite value, a non-positive rate).
    #[error("invalid command: {0}")]
    Command(String),
}
