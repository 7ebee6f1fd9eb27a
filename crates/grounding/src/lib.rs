//! Typed spatial grounding: the learned heart of Pointing-VLA, in candle.
//!
//! A [`backbone::Backbone`] encodes an image and a prompt into multimodal
//! hidden states `H_mm` and a visual feature map `F_vis`. The
//! [`adapter::GroundingAdapter`] reads `H_mm` with expert-specific queries into
//! grounded tokens; typed [`heads`] decode a point (Pointing), a heatmap whose
//! peak is a contact point (OFG), or 8 waypoints (VTG). Each expert carries its
//! own [`lora`] state. [`train`] runs the paper's stage schedule and GRPO
//! refinement; [`metrics`] and [`text_baseline`] score typed readout against
//! Embodied-R1-style text coordinates.

pub mod adapter;
pub mod backbone;
pub mod dataset;
pub mod embedded;
pub mod error;
pub mod eval;
pub mod grpo;
pub mod heads;
pub mod init;
pub mod layers;
pub mod lora;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod objective;
pub mod optim;
pub mod qwen2_5_vl;
pub mod text_baseline;
pub mod tokenizer;
pub mod train;

pub use error::{GroundingError, Result};
