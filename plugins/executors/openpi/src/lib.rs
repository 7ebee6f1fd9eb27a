//! pi0.5 (and any other openpi policy) as a Pointing-VLA policy executor.
//!
//! - [`codec`]: openpi's msgpack-numpy, byte for byte.
//! - [`client`]: the websocket client of openpi's policy protocol and
//!   `GET /healthz`.
//! - [`server`]: the same protocol's server side, for policies written in
//!   Rust (the scripted test policies of the tests and benches).
//! - [`mapping`]: the pipeline's `[executor.config]`: presets, observation
//!   keys, state layout, prompt, action space -> world command.
//! - [`images`]: openpi's resize with padding, the overlay guidance marks.
//! - [`handoff`]: `guidance = "handoff"`, the planner's segments around
//!   the policy's contact.
//! - [`executor`]: the built-in `openpi` policy executor.
//!
//! Facts about the protocol are in `shared/EXECUTORS.md` section 1; this
//! crate's README says how to point a pipeline at a real openpi server.

pub mod client;
pub mod codec;
pub mod executor;
pub mod handoff;
pub mod images;
pub mod mapping;
pub mod server;

pub use client::{ClientOptions, PolicyClient, healthz};
pub use codec::{Dtype, NdArray, NpScalar, Value};
pub use executor::OpenpiExecutor;
pub use mapping::{NAME, OpenpiConfig};
pub use server::{Policy, PolicyServer};

/// Errors of the openpi client, codec, server and executor.
#[derive(Debug, thiserror::Error)]
pub enum OpenpiError {
    /// A frame that is not openpi's msgpack-numpy, or an array that does
    /// not hold together.
    #[error("msgpack-numpy: {0}")]
    Codec(String),
    /// A server URI that cannot be used.
    #[error("policy server URI `{uri}`: {message}")]
    Uri { uri: String, message: String },
    /// Connection refused, reset, or closed mid-episode.
    #[error("policy unreachable at {uri}: {message}")]
    Unreachable { uri: String, message: String },
    /// No reply within the per-call timeout.
    #[error("policy at {uri} gave no reply within {timeout:?} (awaiting {what})")]
    Timeout {
        uri: String,
        timeout: std::time::Duration,
        what: String,
    },
    /// The server failed: the text frame it sent (its traceback) and how it
    /// closed.
    #[error("policy server at {uri} failed ({close}); its traceback:\n{traceback}")]
    Server {
        uri: String,
        close: String,
        traceback: String,
    },
    /// A frame that decodes but is not what the protocol sends there.
    #[error("policy server at {uri} broke the protocol: {message}")]
    Protocol { uri: String, message: String },
    /// A server that could not be started.
    #[error("cannot serve a policy on {0}")]
    Serve(String),
}
