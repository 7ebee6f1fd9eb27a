//! The backbone registry: every kind a pipeline's `[backbone] kind` names,
//! opened as a [`ReadoutModel`].
//!
//! A kind registers itself with `inventory::submit!` like a built-in
//! executor: its name, a one-line summary, how to check a checkpoint
//! directory without loading weights, and how to open it. The runner and
//! `pvla check` go through [`find`] only and know nothing backbone-specific,
//! so adding a backbone is a module with a [`ReadoutModel`] and one
//! [`RegisteredBackbone`]. Two are built in: [`embedded`] (the model `pvla
//! train` writes, typed heads and text) and [`qwen2_5_vl`] (a Hugging Face
//! Qwen2.5-VL checkpoint: Embodied-R1, NORA-1.5; its text answers, and typed
//! heads trained on it frozen when `[backbone] heads` names them).

pub mod embedded;
pub mod qwen2_5_vl;

use std::path::Path;

use candle_core::Device;
use pvla_backbone::Expert;
use pvla_contracts::RgbImage;

use crate::error::Result;
use crate::model::{Phrasings, Prediction};

/// What a loaded backbone reports about itself for one observation size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackboneInfo {
    /// The width of its hidden states `H_mm` (D).
    pub hidden_size: usize,
    /// The visual token grid (rows, columns) of `F_vis` for this observation.
    pub visual_grid: (usize, usize),
    /// The image size (width, height) in pixels its text coordinates refer
    /// to: the backbone's own input, after its resize.
    pub text_frame: (u32, u32),
    /// What loading found worth saying (the checkpoint's kind, tensors it
    /// holds that were not loaded); `pvla check` prints them.
    pub notes: Vec<String>,
}

/// Where a backbone's weights are.
#[derive(Debug, Clone, Copy)]
pub struct CheckpointPaths<'a> {
    /// The backbone's checkpoint directory (`[backbone] checkpoint`).
    pub checkpoint: &'a Path,
    /// Typed heads trained on that backbone while it stayed frozen
    /// (`[backbone] heads`: the directory `pvla train` writes with
    /// `heads.json`), for kinds whose checkpoint holds none.
    pub heads: Option<&'a Path>,
}

/// What a backbone's typed heads were trained as, for one observation size:
/// what a pipeline's heads are bound against.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypedHeadsInfo {
    /// The experts with trained heads.
    pub experts: Vec<Expert>,
    /// The experts with a LoRA state on the backbone.
    pub loras: Vec<Expert>,
    /// The adapter's learned queries per expert.
    pub queries: usize,
    /// The VTG head's waypoints.
    pub waypoints: usize,
    /// The OFG heatmap (rows, columns) for this observation size.
    pub ofg_heatmap: (usize, usize),
    /// The query templates the heads were trained with; `None` when the
    /// checkpoint does not record them.
    pub phrasings: Option<Phrasings>,
}

/// A backbone opened from its checkpoint, with the typed heads it carries.
///
/// Images are observations at any size: each backbone resizes them the way
/// it was trained to (the embedded one to its fixed input by area
/// resampling, Qwen2.5-VL by its own smart resize).
pub trait ReadoutModel: Send {
    /// Hidden size, visual grid and text frame for a `width` x `height` observation.
    fn info(&self, width: u32, height: u32) -> Result<BackboneInfo>;
    /// The typed heads trained on this backbone, if it has any, as they
    /// read a `width` x `height` observation (the runner binds a pipeline's
    /// typed heads against this).
    fn typed(&self, width: u32, height: u32) -> Result<Option<TypedHeadsInfo>>;
    /// `expert`'s typed head for `query`, the backbone under `lora`'s state.
    fn read_typed(
        &self,
        image: &RgbImage,
        query: &str,
        expert: Expert,
        lora: Option<Expert>,
    ) -> Result<Prediction>;
    /// Greedy decoding of at most `max_new_tokens` after `prompt`, with base weights.
    fn generate(&self, image: &RgbImage, prompt: &str, max_new_tokens: usize) -> Result<String>;
}

/// Checks the checkpoint (and heads) directories without loading them.
pub type LocateCheckpoint = fn(&CheckpointPaths) -> Result<()>;
/// Opens a checkpoint (and heads) on a device.
pub type OpenCheckpoint = fn(&CheckpointPaths, &Device) -> Result<Box<dyn ReadoutModel>>;

/// A backbone kind, registered with `inventory::submit!`.
pub struct RegisteredBackbone {
    /// The name a pipeline's `[backbone] kind = "..."` uses.
    pub kind: &'static str,
    /// One line for `pvla check`: what the checkpoint is.
    pub summary: &'static str,
    /// Names what the checkpoint directory lacks, if anything.
    pub locate: LocateCheckpoint,
    pub open: OpenCheckpoint,
}

inventory::collect!(RegisteredBackbone);

/// Every registered kind linked into this binary, sorted.
pub fn kinds() -> Vec<&'static str> {
    let mut kinds: Vec<_> = inventory::iter::<RegisteredBackbone>
        .into_iter()
        .map(|b| b.kind)
        .collect();
    kinds.sort_unstable();
    kinds
}

/// The registered backbone `kind`.
pub fn find(kind: &str) -> Result<&'static RegisteredBackbone> {
    inventory::iter::<RegisteredBackbone>
        .into_iter()
        .find(|b| b.kind == kind)
        .ok_or_else(|| {
            pvla_backbone::BackboneError::Unknown {
                what: "backbone kind",
                name: kind.to_string(),
                known: kinds().join(", "),
            }
            .into()
        })
}

/// The one prediction of a one-image batch.
fn only_prediction(mut predictions: Vec<Prediction>) -> Result<Prediction> {
    match (predictions.pop(), predictions.is_empty()) {
        (Some(prediction), true) => Ok(prediction),
        (got, _) => Err(crate::GroundingError::Unsupported(format!(
            "{} predictions for one image",
            predictions.len() + usize::from(got.is_some())
        ))),
    }
}

/// The observation as an `image` crate buffer of the same size.
fn to_image(image: &RgbImage) -> Result<image::RgbImage> {
    image::RgbImage::from_raw(image.width, image.height, image.data.clone()).ok_or_else(|| {
        pvla_backbone::BackboneError::Shape {
            what: "observation image".into(),
            got: vec![image.data.len()],
            expected: format!(
                "{} bytes ({}x{}x3)",
                image.width * image.height * 3,
                image.width,
                image.height
            ),
        }
        .into()
    })
}
