//! The backbone interface: image + prompt -> multimodal hidden states.
//!
//! A backbone turns one RGB image and one prompt into
//! * `H_mm` [N, D]: hidden states of the multimodal sequence, from whichever
//!   layer the backbone is configured to expose;
//! * `F_vis` [C, h, w]: the visual tower's feature map on its (merged) patch
//!   grid, the input of the OFG head;
//! * which token ranges of `H_mm` are visual and which are the prompt.
//!
//! For Qwen2.5-VL (Embodied-R1, NORA-1.5), `hidden` is the LLM's hidden states
//! of `<|vision_start|> image_pad... <|vision_end|> text`, `visual_range` the
//! image_pad positions and `visual_features` the merger output reshaped to the
//! grid_thw / 2 merged grid. Every expert may carry its own LoRA state, so
//! `encode` names the expert whose LoRA to apply (or `None` for base weights).
//!
//! The text-coordinate baseline needs generation as well: [`TextGenerator`].

use std::ops::Range;

use candle_core::{DType, Device, Tensor};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::{BackboneError, Result};

/// A typed spatial expert: each has its own LoRA state, queries and decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expert {
    /// Pointing: one point (PLACE).
    Pointing,
    /// Object-functional grounding heatmap (PICK).
    Ofg,
    /// Visual trace grounding: T waypoints.
    Vtg,
    /// Attention-readout ablation baseline.
    Attention,
}

impl Expert {
    /// Every expert, in checkpoint order.
    pub const ALL: [Expert; 4] = [
        Expert::Pointing,
        Expert::Ofg,
        Expert::Vtg,
        Expert::Attention,
    ];

    /// The head-kind name used in configs and tensor names.
    pub fn as_str(self) -> &'static str {
        match self {
            Expert::Pointing => "pointing",
            Expert::Ofg => "ofg",
            Expert::Vtg => "vtg",
            Expert::Attention => "attention",
        }
    }

    /// Parses a head-kind name.
    pub fn parse(name: &str) -> Result<Self> {
        Expert::ALL
            .into_iter()
            .find(|e| e.as_str() == name)
            .ok_or_else(|| BackboneError::Unknown {
                what: "expert",
                name: name.to_string(),
                known: Expert::ALL.map(Expert::as_str).join(", "),
            })
    }

    /// Whether the expert reads through the Grounding Adapter (VTG attends `H_mm` directly).
    pub fn uses_adapter(self) -> bool {
        !matches!(self, Expert::Vtg)
    }
}

impl std::fmt::Display for Expert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What one `encode` call yields for one sample.
#[derive(Debug, Clone)]
pub struct BackboneOutput {
    /// `H_mm` [N, D].
    pub hidden: Tensor,
    /// `F_vis` [C, h, w].
    pub visual_features: Tensor,
    /// Positions of the visual tokens in `hidden`, in row-major grid order.
    pub visual_range: Range<usize>,
    /// Positions of the prompt tokens in `hidden`.
    pub text_range: Range<usize>,
}

/// A batch of encodings, padded to one length.
#[derive(Debug, Clone)]
pub struct BatchedOutput {
    /// [B, N, D], zero at padded positions.
    pub hidden: Tensor,
    /// [B, N], 1 for real tokens and 0 for padding.
    pub key_mask: Tensor,
    /// [B, C, h, w].
    pub visual_features: Tensor,
    /// Visual token positions (the same for every sample of a batch).
    pub visual_range: Range<usize>,
    /// The input images [B, 3, H, W] in [-1, 1], from a backbone with a fixed
    /// input size; an OFG head with a pixel skip reads them.
    pub pixels: Option<Tensor>,
}

impl BackboneOutput {
    /// Checks the shape contract and that every value is finite.
    pub fn validate(&self) -> Result<()> {
        let dims = self.hidden.dims();
        if dims.len() != 2 {
            return Err(BackboneError::Shape {
                what: "H_mm".into(),
                got: dims.to_vec(),
                expected: "[N, D]".into(),
            });
        }
        let n = dims[0];
        if self.visual_range.end > n || self.text_range.end > n || self.visual_range.is_empty() {
            return Err(BackboneError::Shape {
                what: format!(
                    "token ranges visual {:?} text {:?}",
                    self.visual_range, self.text_range
                ),
                got: dims.to_vec(),
                expected: "non-empty visual range inside N".into(),
            });
        }
        if self.visual_features.rank() != 3 {
            return Err(BackboneError::Shape {
                what: "F_vis".into(),
                got: self.visual_features.dims().to_vec(),
                expected: "[C, h, w]".into(),
            });
        }
        ensure_finite("H_mm", &self.hidden)?;
        ensure_finite("F_vis", &self.visual_features)
    }

    /// Stacks single encodings into a padded batch (all must share the visual range and F_vis shape).
    pub fn batch(outputs: &[BackboneOutput]) -> Result<BatchedOutput> {
        let first = outputs
            .first()
            .ok_or_else(|| BackboneError::Unsupported("cannot batch zero encodings".into()))?;
        let n_max = outputs
            .iter()
            .map(|o| o.hidden.dim(0))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let n_max = n_max.into_iter().max().unwrap_or(0);
        let dev = first.hidden.device();
        let mut hidden = Vec::with_capacity(outputs.len());
        let mut masks = Vec::with_capacity(outputs.len());
        for (i, o) in outputs.iter().enumerate() {
            if o.visual_range != first.visual_range
                || o.visual_features.dims() != first.visual_features.dims()
            {
                return Err(BackboneError::Shape {
                    what: format!("encoding {i} of the batch"),
                    got: o.visual_features.dims().to_vec(),
                    expected: format!(
                        "{:?} with visual range {:?}",
                        first.visual_features.dims(),
                        first.visual_range
                    ),
                });
            }
            let (n, d) = o.hidden.dims2()?;
            let h = if n < n_max {
                Tensor::cat(
                    &[
                        o.hidden.clone(),
                        Tensor::zeros((n_max - n, d), DType::F32, dev)?,
                    ],
                    0,
                )?
            } else {
                o.hidden.clone()
            };
            hidden.push(h);
            let mut m = vec![1f32; n];
            m.resize(n_max, 0.0);
            masks.push(Tensor::from_vec(m, n_max, dev)?);
        }
        let vis: Vec<Tensor> = outputs.iter().map(|o| o.visual_features.clone()).collect();
        Ok(BatchedOutput {
            hidden: Tensor::stack(&hidden, 0)?,
            key_mask: Tensor::stack(&masks, 0)?,
            visual_features: Tensor::stack(&vis, 0)?,
            visual_range: first.visual_range.clone(),
            pixels: None,
        })
    }
}

/// Fails on the first NaN or infinity in `t`, naming `what` and the value.
pub fn ensure_finite(what: &str, t: &Tensor) -> Result<()> {
    let values = t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?;
    if let Some((index, value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(BackboneError::NonFinite {
            what: what.to_string(),
            value: *value,
            index,
        });
    }
    Ok(())
}

/// A vision-language backbone the typed heads read from.
pub trait Backbone {
    /// A short name for messages and reports.
    fn name(&self) -> &str;
    /// D, the width of `H_mm`.
    fn hidden_size(&self) -> usize;
    /// C, the channels of `F_vis`.
    fn visual_channels(&self) -> usize;
    /// The image size (width, height) the backbone accepts, if it is fixed.
    fn image_size(&self) -> Option<(u32, u32)>;
    /// The device its tensors live on.
    fn device(&self) -> &Device;
    /// Encodes one image and prompt with the LoRA state of `expert` (base weights for `None`).
    fn encode(
        &self,
        image: &RgbImage,
        prompt: &str,
        expert: Option<Expert>,
    ) -> Result<BackboneOutput>;

    /// Encodes a batch; the default encodes one by one and pads.
    fn encode_batch(
        &self,
        images: &[&RgbImage],
        prompts: &[&str],
        expert: Option<Expert>,
    ) -> Result<BatchedOutput> {
        if images.len() != prompts.len() {
            return Err(BackboneError::Shape {
                what: "prompts".into(),
                got: vec![prompts.len()],
                expected: format!("one per image ({})", images.len()),
            });
        }
        let outs = images
            .iter()
            .zip(prompts)
            .map(|(im, p)| self.encode(im, p, expert))
            .collect::<Result<Vec<_>>>()?;
        BackboneOutput::batch(&outs)
    }
}

/// The result of decoding text from a backbone.
#[derive(Debug, Clone, PartialEq)]
pub struct Generation {
    /// The decoded text.
    pub text: String,
    /// How many tokens were generated (the EOS included if emitted).
    pub generated_tokens: usize,
}

/// A backbone that can also answer in text (the text-coordinate baseline).
pub trait TextGenerator: Backbone {
    /// Greedy decoding of at most `max_new_tokens` tokens after `prompt`.
    fn generate(&self, image: &RgbImage, prompt: &str, max_new_tokens: usize)
    -> Result<Generation>;
}

/// Checks an image against a fixed backbone size.
pub fn check_image_size(backbone: &str, image: &RgbImage, want: (u32, u32)) -> Result<()> {
    if image.dimensions() != want {
        return Err(BackboneError::ImageSize {
            backbone: backbone.to_string(),
            got_width: image.width(),
            got_height: image.height(),
            want_width: want.0,
            want_height: want.1,
        });
    }
    Ok(())
}

/// An RGB image as a [3, H, W] tensor scaled to [-1, 1].
pub fn image_tensor(image: &RgbImage, device: &Device) -> Result<Tensor> {
    let (w, h) = image.dimensions();
    let data: Vec<f32> = image
        .as_raw()
        .iter()
        .map(|&b| f32::from(b) / 127.5 - 1.0)
        .collect();
    Ok(Tensor::from_vec(data, (h as usize, w as usize, 3), device)?
        .permute((2, 0, 1))?
        .contiguous()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_hidden_states_are_an_error_naming_the_value() {
        let dev = Device::Cpu;
        let out = BackboneOutput {
            hidden: Tensor::new(&[[0f32, 1.0], [f32::NAN, 2.0]], &dev).unwrap(),
            visual_features: Tensor::zeros((2, 1, 1), DType::F32, &dev).unwrap(),
            visual_range: 0..1,
            text_range: 1..2,
        };
        let err = out.validate().unwrap_err().to_string();
        assert!(
            err.contains("H_mm contains a non-finite value (NaN) at flat index 2"),
            "{err}"
        );
    }

    #[test]
    fn expert_names_parse_and_unknown_names_are_listed() {
        for e in Expert::ALL {
            assert_eq!(Expert::parse(e.as_str()).unwrap(), e);
        }
        let err = Expert::parse("laser").unwrap_err().to_string();
        assert!(
            err.contains("`laser`") && err.contains("pointing, ofg, vtg, attention"),
            "{err}"
        );
    }
}
