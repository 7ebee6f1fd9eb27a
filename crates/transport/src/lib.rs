//! Transport for Pointing-VLA: messages between the processes of a lab
//! (the backbone's GPU box, the robot's computer, a remote policy server).
//!
//! - [`message`]: the versioned messages ([`SpatialTarget`],
//!   [`ObservationMsg`], [`Heartbeat`], and the calls and answers of remote
//!   executors and worlds: [`ExecuteRequestMsg`], [`ExecuteResult`],
//!   [`EpisodeSpecMsg`], [`CommandMsg`], [`ApplyReportMsg`],
//!   [`EvaluationMsg`], [`ControlMsg`], [`DescriptionMsg`],
//!   [`SceneBoxesMsg`], [`GraspHintRequest`], [`GraspPoseMsg`],
//!   [`ErrorMsg`]), whose bodies are the plain data of [`pvla_interface`].
//! - [`msgpack`]: their MessagePack encoding (used on Zenoh).
//! - [`Transport`]: publish/subscribe on keys and request/reply with a
//!   timeout, async on tokio; [`BlockingTransport`] for non-async callers.
//! - Backends: [`zenoh`] (feature `zenoh`, default) and `lcm` (feature
//!   `lcm`, liblcm through the `lcm-sys` crate, with `lcm-gen`-compatible
//!   encodings of the `.lcm` types in `lcmtypes/`).
//!
//! The crate README documents the wire schemas for peers in other languages.
//!
//! ```no_run
//! # async fn demo() -> Result<(), pvla_transport::TransportError> {
//! use pvla_transport::{Header, Heartbeat, Message, TransportConfig};
//! let transport = pvla_transport::open(&TransportConfig::default()).await?;
//! let beat = Heartbeat { header: Header::now("executor"), node: "executor".into(), sequence: 0 };
//! transport.publish("pvla/heartbeat", &Message::Heartbeat(beat)).await?;
//! # Ok(()) }
//! ```

pub mod blocking;
pub mod config;
pub mod error;
#[cfg(feature = "lcm")]
pub mod lcm;
pub mod message;
pub mod msgpack;
pub mod transport;
#[cfg(feature = "zenoh")]
pub mod zenoh;

use std::sync::Arc;

pub use blocking::{BlockingSubscription, BlockingTransport};
pub use config::{Backend, LcmConfig, TransportConfig, ZenohConfig};
pub use error::TransportError;
pub use message::{
    ApplyReportMsg, CommandMsg, ControlMsg, DescriptionKind, DescriptionMsg, EpisodeSpecMsg,
    ErrorKind, ErrorMsg, EvaluationMsg, ExecuteRequestMsg, ExecuteResult, GraspHintRequest,
    GraspPoseMsg, Header, Heartbeat, Message, MessageKind, ObservationMsg, SCHEMA_VERSION,
    SceneBoxesMsg, SpatialTarget, now_ns,
};
pub use transport::{Received, RequestHandler, Service, Subscription, Transport};

/// Opens the backend `config` names.
pub async fn open(config: &TransportConfig) -> Result<Arc<dyn Transport>, TransportError> {
    match config.kind {
        #[cfg(feature = "zenoh")]
        Backend::Zenoh => Ok(Arc::new(zenoh::ZenohTransport::open(&config.zenoh).await?)),
        #[cfg(feature = "lcm")]
        Backend::Lcm => Ok(Arc::new(lcm::LcmTransport::open(&config.lcm)?)),
        #[allow(unreachable_patterns)]
        other => Err(TransportError::Config(format!(
            "transport kind = \"{}\" needs pvla-transport built with feature `{}`",
            backend_name(other),
            backend_name(other)
        ))),
    }
}

fn backend_name(backend: Backend) -> &'static str {
    match backend {
        Backend::Zenoh => "zenoh",
        Backend::Lcm => "lcm",
    }
}
