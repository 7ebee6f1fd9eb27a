//! `qwen2_5_vl`: a Hugging Face Qwen2.5-VL checkpoint (Embodied-R1,
//! NORA-1.5), read through its text answers: no typed heads trained on its
//! hidden states ship yet.

use std::path::Path;

use candle_core::Device;
use pvla_backbone::Expert;
use pvla_backbone::TextGenerator;
use pvla_backbone::qwen2_5_vl::preprocess::smart_resize;
use pvla_backbone::qwen2_5_vl::{CheckpointFiles, Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_contracts::RgbImage;

use super::{BackboneInfo, ReadoutModel, RegisteredBackbone, to_image};
use crate::error::{GroundingError, Result};
use crate::model::{GroundingModel, Prediction};

fn locate(dir: &Path) -> Result<()> {
    CheckpointFiles::locate(dir)?;
    Ok(())
}

/// On the GPU when `pvla-backbone`'s `cuda` feature is built in and a device
/// is present (the 3B model in f32 needs about 15 GB), else on `device`.
fn open(dir: &Path, device: &Device) -> Result<Box<dyn ReadoutModel>> {
    let device = match device {
        Device::Cpu => Device::cuda_if_available(0)?,
        other => other.clone(),
    };
    Ok(Box::new(Qwen(open_qwen2_5_vl(
        dir,
        Qwen25VlOptions {
            device,
            ..Qwen25VlOptions::default()
        },
    )?)))
}

inventory::submit!(RegisteredBackbone {
    kind: "qwen2_5_vl",
    summary: "Qwen2.5-VL from a Hugging Face checkpoint directory (Embodied-R1, NORA-1.5); text heads",
    locate,
    open,
});

struct Qwen(Qwen25Vl);

impl ReadoutModel for Qwen {
    fn info(&self, width: u32, height: u32) -> Result<BackboneInfo> {
        let p = self.0.preprocessor();
        let (rh, rw) = smart_resize(height, width, p.factor(), p.min_pixels, p.max_pixels)?;
        let f = p.factor() as usize;
        Ok(BackboneInfo {
            hidden_size: self.0.config().text.hidden_size,
            visual_grid: (rh as usize / f, rw as usize / f),
            text_frame: (rw, rh),
            notes: self.0.checkpoint_notes().to_vec(),
        })
    }

    fn typed(&self) -> Option<&GroundingModel> {
        None
    }

    fn read_typed(
        &self,
        _image: &RgbImage,
        _query: &str,
        expert: Expert,
        _lora: Option<Expert>,
    ) -> Result<Prediction> {
        Err(GroundingError::Unsupported(format!(
            "a `{expert}` head needs head weights trained on qwen2_5_vl hidden states, which are not shipped; on this backbone `pvla run` reads `text` heads (the Embodied-R1 baseline)"
        )))
    }

    fn generate(&self, image: &RgbImage, prompt: &str, max_new_tokens: usize) -> Result<String> {
        Ok(self
            .0
            .generate(&to_image(image)?, prompt, max_new_tokens)?
            .text)
    }
}
