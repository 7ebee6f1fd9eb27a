//! `embedded`: the model directory `pvla train` writes (the embedded
//! backbone with the adapter, the typed heads and their LoRA states).

use candle_core::Device;
use pvla_backbone::Expert;
use pvla_backbone::embedded::DecodeOptions;
use pvla_contracts::RgbImage;

use super::{
    BackboneInfo, CheckpointPaths, ReadoutModel, RegisteredBackbone, TypedHeadsInfo, to_image,
};
use crate::error::Result;
use crate::model::{GroundingModel, Prediction};

/// The files `GroundingModel::load` reads first; the part files are named by
/// `model.json` and checked as they load.
const REQUIRED: [&str; 2] = ["model.json", "tokenizer.json"];

fn locate(paths: &CheckpointPaths) -> Result<()> {
    if let Some(heads) = paths.heads {
        return Err(crate::GroundingError::Unsupported(format!(
            "heads = `{}`: an embedded model's directory holds its own heads; `heads` names heads trained on a frozen backbone (qwen2_5_vl)",
            heads.display()
        )));
    }
    let dir = paths.checkpoint;
    for file in REQUIRED {
        if !dir.join(file).is_file() {
            return Err(crate::GroundingError::Unsupported(format!(
                "no embedded model at `{}`: {file} is missing (a directory with model.json, tokenizer.json and the part files that `pvla train` writes to <out>/checkpoint)",
                dir.display()
            )));
        }
    }
    Ok(())
}

fn open(paths: &CheckpointPaths, device: &Device) -> Result<Box<dyn ReadoutModel>> {
    locate(paths)?;
    Ok(Box::new(Embedded(GroundingModel::load(
        paths.checkpoint,
        device,
    )?)))
}

inventory::submit!(RegisteredBackbone {
    kind: "embedded",
    summary: "the embedded backbone with its typed heads (the directory `pvla train` writes)",
    locate,
    open,
});

struct Embedded(GroundingModel);

impl Embedded {
    /// The observation at the backbone's input size, area-resampled as the
    /// data set generator resamples its training images.
    fn input(&self, image: &RgbImage) -> Result<image::RgbImage> {
        let c = &self.0.config().backbone;
        to_image(&image.resized_area(c.image_width, c.image_height)?)
    }
}

impl ReadoutModel for Embedded {
    fn info(&self, _width: u32, _height: u32) -> Result<BackboneInfo> {
        let c = &self.0.config().backbone;
        Ok(BackboneInfo {
            hidden_size: c.hidden,
            visual_grid: c.grid(),
            text_frame: (c.image_width, c.image_height),
            notes: Vec::new(),
        })
    }

    fn typed(&self, _width: u32, _height: u32) -> Result<Option<TypedHeadsInfo>> {
        let c = self.0.config();
        let (gh, gw) = c.backbone.grid();
        let s = c.heads.ofg_upsample;
        Ok(Some(TypedHeadsInfo {
            experts: c.experts.clone(),
            // Every expert of the embedded model carries its LoRA state.
            loras: c.experts.clone(),
            queries: c.adapter.queries,
            waypoints: c.heads.waypoints,
            ofg_heatmap: (gh * s, gw * s),
            phrasings: (!c.phrasings.is_empty()).then(|| c.phrasings.clone()),
        }))
    }

    fn read_typed(
        &self,
        image: &RgbImage,
        query: &str,
        expert: Expert,
        lora: Option<Expert>,
    ) -> Result<Prediction> {
        let input = self.input(image)?;
        super::only_prediction(
            self.0
                .predict_with_lora(&[&input], &[query], expert, lora)?,
        )
    }

    fn generate(&self, image: &RgbImage, prompt: &str, max_new_tokens: usize) -> Result<String> {
        let input = self.input(image)?;
        let generation = self.0.backbone().generate_with(
            &input,
            prompt,
            DecodeOptions {
                max_new_tokens,
                ..DecodeOptions::default()
            },
        )?;
        Ok(generation.text)
    }
}
