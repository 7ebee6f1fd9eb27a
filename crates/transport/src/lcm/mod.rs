//! The LCM backend (feature `lcm`).
//!
//! - [`schema`]: the `.lcm` definitions in `lcmtypes/` and their fingerprints.
//! - [`codec`]: encode/decode of the messages as those types, byte for byte
//!   what `lcm-gen` generated code produces.
//! - [`bus`]: [`LcmTransport`], publish/subscribe and request/reply through liblcm.

pub mod bus;
pub mod codec;
pub mod schema;

pub use bus::{LcmTransport, reply_channel, request_channel};
