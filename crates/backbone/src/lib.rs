//! Backbone readout: a vision-language model turned into multimodal hidden
//! states for the typed heads of `pvla-grounding`.
//!
//! A [`Backbone`] encodes an image and a prompt into hidden states `H_mm` and
//! a visual feature map `F_vis` ([`BackboneOutput`]); a [`TextGenerator`]
//! decodes text (the Embodied-R1 text-coordinate baseline). Two backbones are
//! built in: the small [`embedded`] one the project trains and ships, and
//! [`qwen2_5_vl`] (Embodied-R1's and NORA-1.5's architecture) loaded from a
//! Hugging Face checkpoint. Each expert may carry its own [`lora`] state on
//! the backbone's projections, so encoding names the [`Expert`] whose LoRA
//! applies. [`tokenizer`] is the embedded backbone's vocabulary; Qwen2.5-VL's
//! chat template lives with it in [`qwen2_5_vl::chat`]. [`fingerprint`]
//! names a checkpoint's contents, for what is valid for one checkpoint only
//! (typed heads trained on a frozen backbone, cached hidden states).

mod backbone;
pub mod embedded;
pub mod error;
pub mod fingerprint;
pub mod init;
pub mod layers;
pub mod lora;
pub mod qwen2_5_vl;
pub mod tokenizer;

pub use backbone::*;
pub use error::{BackboneError, Result};
