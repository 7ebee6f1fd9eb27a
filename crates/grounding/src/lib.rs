//! Typed spatial grounding: the learned readout of Pointing-VLA, in candle.
//!
//! A `pvla_backbone::Backbone` encodes an image and a prompt into multimodal
//! hidden states `H_mm` and a visual feature map `F_vis`. The
//! [`adapter::GroundingAdapter`] reads `H_mm` with expert-specific queries into
//! grounded tokens; typed [`heads`] decode a point (Pointing), a heatmap whose
//! peak is a contact point (OFG), or 8 waypoints (VTG). [`typed`] holds the
//! adapter, queries and heads of one backbone as parameter groups, reading
//! any backbone's output; [`model`] binds the embedded backbone and them into
//! one loadable model; [`losses`] and
//! [`metrics`] define what the heads are trained and scored on; [`readout`]
//! is the registry of backbone kinds a pipeline can name; and
//! [`text_baseline`] is the Embodied-R1-style text-coordinate readout they are
//! compared against. Training lives in `pvla-training`, which inference never
//! builds.

pub mod adapter;
pub mod error;
pub mod heads;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod readout;
pub mod text_baseline;
pub mod typed;

pub use error::{GroundingError, Result};
