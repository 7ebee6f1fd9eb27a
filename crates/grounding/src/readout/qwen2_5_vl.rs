//! `qwen2_5_vl`: a Hugging Face Qwen2.5-VL checkpoint (Embodied-R1,
//! NORA-1.5), read through its text answers, and through typed heads trained
//! on it while it stayed frozen when the pipeline names them
//! (`[backbone] heads`, the directory `pvla train` writes with `heads.json`).

use candle_core::Device;
use pvla_backbone::qwen2_5_vl::preprocess::smart_resize;
use pvla_backbone::qwen2_5_vl::{CheckpointFiles, Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_backbone::{Backbone, BackboneOutput, Expert, TextGenerator};
use pvla_contracts::RgbImage;

use super::{
    BackboneInfo, CheckpointPaths, ReadoutModel, RegisteredBackbone, TypedHeadsInfo, to_image,
};
use crate::error::Result;
use crate::model::Prediction;
use crate::typed::{BackboneWidths, HEADS_FILE, HeadsCheckpoint, TypedHeads};

fn locate(paths: &CheckpointPaths) -> Result<()> {
    CheckpointFiles::locate(paths.checkpoint)?;
    if let Some(heads) = paths.heads
        && !heads.join(HEADS_FILE).is_file()
    {
        return Err(crate::GroundingError::Unsupported(format!(
            "heads = `{}`: no {HEADS_FILE} there (typed heads trained on this backbone are the checkpoint directory `pvla train` writes with [backbone] kind = \"qwen2_5_vl\", e.g. examples/train/embodied_r1_heads.toml)",
            heads.display()
        )));
    }
    Ok(())
}

/// On the GPU when `pvla-backbone`'s `cuda` feature is built in and a device
/// is present (the 3B model in f32 needs about 15 GB), else on `device`.
/// Heads named by `paths.heads` must have been trained on this very
/// checkpoint: its fingerprint (every file's bytes, read once: seconds for
/// a 3B model in a release build) must match the one they record.
fn open(paths: &CheckpointPaths, device: &Device) -> Result<Box<dyn ReadoutModel>> {
    locate(paths)?;
    let device = match device {
        Device::Cpu => Device::cuda_if_available(0)?,
        other => other.clone(),
    };
    let model = open_qwen2_5_vl(
        paths.checkpoint,
        Qwen25VlOptions {
            device: device.clone(),
            ..Qwen25VlOptions::default()
        },
    )?;
    let heads = paths
        .heads
        .map(|dir| {
            HeadsCheckpoint::load_verified(
                dir,
                KIND,
                paths.checkpoint,
                &model.fingerprint_settings(),
                BackboneWidths {
                    hidden_size: model.hidden_size(),
                    visual_channels: model.visual_channels(),
                },
                &device,
            )
        })
        .transpose()?;
    Ok(Box::new(Qwen { model, heads }))
}

const KIND: &str = "qwen2_5_vl";

inventory::submit!(RegisteredBackbone {
    kind: KIND,
    summary: "Qwen2.5-VL from a Hugging Face checkpoint directory (Embodied-R1, NORA-1.5): text heads, and typed heads trained on it frozen ([backbone] heads)",
    locate,
    open,
});

/// The backbone and, when the pipeline names them, typed heads trained on it.
struct Qwen {
    model: Qwen25Vl,
    heads: Option<(HeadsCheckpoint, TypedHeads)>,
}

impl Qwen {
    /// The merged visual grid (rows, columns) of a `width` x `height` image.
    fn grid(&self, width: u32, height: u32) -> Result<(usize, usize)> {
        let p = self.model.preprocessor();
        let (rh, rw) = smart_resize(height, width, p.factor(), p.min_pixels, p.max_pixels)?;
        let f = p.factor() as usize;
        Ok((rh as usize / f, rw as usize / f))
    }
}

impl ReadoutModel for Qwen {
    fn info(&self, width: u32, height: u32) -> Result<BackboneInfo> {
        let (gh, gw) = self.grid(width, height)?;
        let f = self.model.preprocessor().factor();
        Ok(BackboneInfo {
            hidden_size: self.model.config().text.hidden_size,
            visual_grid: (gh, gw),
            // The smart-resized image: the merged grid times the merge factor.
            text_frame: (gw as u32 * f, gh as u32 * f),
            notes: self.model.checkpoint_notes().to_vec(),
        })
    }

    fn typed(&self, width: u32, height: u32) -> Result<Option<TypedHeadsInfo>> {
        let Some((ckpt, _)) = &self.heads else {
            return Ok(None);
        };
        let (gh, gw) = self.grid(width, height)?;
        let s = ckpt.heads.ofg_upsample;
        Ok(Some(TypedHeadsInfo {
            experts: ckpt.experts.clone(),
            // The backbone is frozen: no expert has a LoRA state on it.
            loras: Vec::new(),
            queries: ckpt.adapter.queries,
            waypoints: ckpt.heads.waypoints,
            ofg_heatmap: (gh * s, gw * s),
            phrasings: (!ckpt.phrasings.is_empty()).then(|| ckpt.phrasings.clone()),
        }))
    }

    fn read_typed(
        &self,
        image: &RgbImage,
        query: &str,
        expert: Expert,
        lora: Option<Expert>,
    ) -> Result<Prediction> {
        let Some((_, heads)) = &self.heads else {
            return Err(crate::GroundingError::Unsupported(format!(
                "a `{expert}` head needs typed heads trained on this qwen2_5_vl checkpoint: name them with [backbone] heads (`pvla train` with [backbone] kind = \"qwen2_5_vl\" writes them)"
            )));
        };
        if let Some(l) = lora {
            return Err(crate::GroundingError::Unsupported(format!(
                "lora `{l}`: the qwen2_5_vl backbone is frozen under its typed heads and carries no LoRA state"
            )));
        }
        let out = self.model.encode(&to_image(image)?, query, None)?;
        let enc = BackboneOutput::batch(&[out])?;
        let (_, _, gh, gw) = enc.visual_features.dims4()?;
        let raw = heads.forward(&enc, expert)?;
        super::only_prediction(TypedHeads::decode(
            &raw,
            (gh, gw),
            (image.width, image.height),
        )?)
    }

    fn generate(&self, image: &RgbImage, prompt: &str, max_new_tokens: usize) -> Result<String> {
        Ok(self
            .model
            .generate(&to_image(image)?, prompt, max_new_tokens)?
            .text)
    }
}
