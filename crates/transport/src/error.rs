//! The one error type of this crate.

use std::time::Duration;

/// Everything that can go wrong when encoding, decoding or moving a message.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The bytes are not a message of this crate: truncated, random, or a
    /// field of the wrong type or size. `format` is `msgpack` or `lcm`.
    #[error("cannot decode {format} message: {reason}")]
    Decode {
        format: &'static str,
        reason: String,
    },
    /// A well-formed envelope written by a newer (or older) schema.
    #[error(
        "unsupported schema version {found} in {format} message (this build reads version {supported})"
    )]
    UnsupportedVersion {
        format: &'static str,
        found: u32,
        supported: u32,
    },
    /// An envelope naming a message type this build does not know.
    #[error("unknown {format} message type `{found}` (known: {known})")]
    UnknownMessageType {
        format: &'static str,
        found: String,
        known: String,
    },
    /// A message that cannot be put on the wire as it is (an array too long
    /// for its length field, rows of unequal length, ...).
    #[error("cannot encode {format} {message}: {reason}")]
    Encode {
        format: &'static str,
        message: &'static str,
        reason: String,
    },
    /// No reply arrived within the request's timeout.
    #[error("no reply to the request on `{key}` within {timeout:?}")]
    Timeout { key: String, timeout: Duration },
    /// The serving peer answered the request with an error instead of a message.
    #[error("the peer serving `{key}` answered with an error: {message}")]
    Remote { key: String, message: String },
    /// The transport configuration was rejected; the message names the field.
    #[error("invalid transport config: {0}")]
    Config(String),
    /// The Zenoh session refused an operation.
    #[error("zenoh {operation} on `{key}` failed: {message}")]
    Zenoh {
        operation: &'static str,
        key: String,
        message: String,
    },
    /// liblcm refused an operation.
    #[error("lcm {operation} on `{channel}` failed: {message}")]
    Lcm {
        operation: &'static str,
        channel: String,
        message: String,
    },
    /// The transport (or the subscription) was closed while waiting on it.
    #[error("transport closed: {0}")]
    Closed(String),
    /// The blocking facade could not start its tokio runtime.
    #[error("cannot start the tokio runtime of the blocking transport: {0}")]
    Runtime(#[source] std::io::Error),
}

impl TransportError {
    pub(crate) fn decode(format: &'static str, reason: impl Into<String>) -> Self {
        TransportError::Decode {
            format,
            reason: reason.into(),
        }
    }
}
