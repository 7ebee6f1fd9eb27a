//! The perception side of a pipeline: the backbone and the typed heads its
//! slots read, bound and checked against the model that is loaded.
//!
//! A pipeline names heads by kind and size; the model directory says what was
//! trained. Binding checks the two agree (query count, heatmap size, waypoint
//! count, the LoRA state a head runs with) and reports a disagreement at the
//! head, so a pipeline never silently reads a head it did not describe.
//!
//! For the embedded backbone the observation is area-resampled to its input
//! size with [`RgbImage::resized_area`], the resize the data set generator
//! applies to its training images; Qwen2.5-VL does its own preprocessing and
//! runs text heads only (no typed heads trained on its hidden states ship). Text heads are the Embodied-R1 baseline: the slot's
//! query wrapped by [`text_baseline::slot_prompt`], greedy decoding, and the
//! reference parser; an answer that does not parse is a failed reading, not a
//! point.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::Device;
use pvla_backbone::embedded::DecodeOptions;
use pvla_backbone::qwen2_5_vl::preprocess::smart_resize;
use pvla_backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_backbone::{Expert, TextGenerator};
use pvla_contracts::{
    Backbone, ContractsError, GeometryKind, HeadSpec, Heatmap, Pipeline, RgbImage, Slot, TextOutput,
};
use pvla_grounding::model::{GroundingModel, Prediction};
use pvla_grounding::text_baseline::{self, Parsed};

use crate::{Result, RunnerError};

/// How a pipeline head is read from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BoundHead {
    /// A typed head, with the backbone under `lora`'s LoRA state.
    Typed {
        expert: Expert,
        lora: Option<Expert>,
    },
    /// Text decoding, parsed into points.
    Text {
        output: TextOutput,
        max_new_tokens: usize,
    },
}

/// What a slot read from its head.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// The pipeline head read.
    pub head: String,
    /// What that head emitted.
    pub emitted: GeometryKind,
    /// The normalized image point the slot consumes (the point, the heatmap
    /// peak, a trajectory's last waypoint); `None` when a text answer gave none.
    pub point: Option<[f64; 2]>,
    pub heatmap: Option<Heatmap>,
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// A text head's raw output.
    pub text: Option<String>,
    /// Why no point came out (a text answer that did not parse, or parsed
    /// outside the image).
    pub failure: Option<String>,
    /// Seconds from the query to the typed value (encode plus head, or
    /// decode plus parse).
    pub readout_s: f64,
}

/// The loaded backbone.
enum Model {
    /// The embedded backbone with its trained adapter, heads and LoRA states.
    Embedded(Box<GroundingModel>),
    /// Qwen2.5-VL from a Hugging Face checkpoint: text heads only, since no
    /// typed heads trained on its hidden states are shipped.
    Qwen(Box<Qwen25Vl>),
}

/// A loaded backbone with the heads of a pipeline bound to it.
pub struct Perception {
    model: Model,
    heads: BTreeMap<String, BoundHead>,
}

impl Perception {
    /// Load the pipeline's backbone and bind the heads its slots use.
    pub fn open(pipeline: &Pipeline) -> Result<Self> {
        let model = match &pipeline.backbone {
            Backbone::Embedded { weights } => {
                if !weights.value.join("model.json").is_file() {
                    return Err(ContractsError::at(
                        &weights.at,
                        format!(
                            "no embedded model at `{}` (a directory with model.json, tokenizer.json and the part files that `pvla train` writes to <out>/checkpoint)",
                            weights.value.display()
                        ),
                    )
                    .into());
                }
                Model::Embedded(Box::new(GroundingModel::load(
                    &weights.value,
                    &Device::Cpu,
                )?))
            }
            // The GPU when pvla-grounding's `cuda` feature is built in and a
            // device is present (the 3B model in f32 needs ~15 GB), else the CPU.
            Backbone::Qwen25Vl { checkpoint } => Model::Qwen(Box::new(open_qwen2_5_vl(
                &checkpoint.value,
                Qwen25VlOptions {
                    device: Device::cuda_if_available(0)
                        .map_err(pvla_backbone::BackboneError::from)?,
                    ..Qwen25VlOptions::default()
                },
            )?)),
        };
        let mut heads = BTreeMap::new();
        for slot in &pipeline.contract.slots {
            let head = pipeline
                .heads
                .get(&slot.head)
                .expect("the contracts crate checks that a slot's head is declared");
            let bound = match &model {
                Model::Embedded(m) => bind(m, &head.name, &head.spec)?,
                Model::Qwen(_) => bind_text_only(&head.name, &head.spec)?,
            };
            heads.insert(slot.head.clone(), bound);
        }
        Ok(Perception { model, heads })
    }

    /// Read `slot`'s head for `query` on `image` (any size; it is resampled).
    pub fn read(&self, slot: &Slot, image: &RgbImage, query: &str) -> Result<Reading> {
        let bound = *self
            .heads
            .get(&slot.head)
            .ok_or_else(|| RunnerError::Head {
                head: slot.head.clone(),
                message: "not bound: Perception::open was given another pipeline".into(),
            })?;
        let started = Instant::now();
        let mut reading = Reading {
            head: slot.head.clone(),
            emitted: slot.emits.kind(),
            point: None,
            heatmap: None,
            trajectory: None,
            text: None,
            failure: None,
            readout_s: 0.0,
        };
        match (&self.model, bound) {
            (Model::Embedded(model), BoundHead::Typed { expert, lora }) => {
                let input = embedded_input(model, image)?;
                let prediction = model
                    .predict_with_lora(&[&input], &[query], expert, lora)?
                    .pop()
                    .expect("one prediction per image");
                reading.readout_s = started.elapsed().as_secs_f64();
                fill_typed(&mut reading, prediction);
            }
            (
                Model::Embedded(model),
                BoundHead::Text {
                    output,
                    max_new_tokens,
                },
            ) => {
                let input = embedded_input(model, image)?;
                let prompt = text_baseline::slot_prompt(query, output);
                let generation = model.backbone().generate_with(
                    &input,
                    &prompt,
                    DecodeOptions {
                        max_new_tokens,
                        ..DecodeOptions::default()
                    },
                )?;
                reading.readout_s = started.elapsed().as_secs_f64();
                fill_text(&mut reading, &generation.text, input.dimensions(), slot);
                reading.text = Some(generation.text);
            }
            (
                Model::Qwen(model),
                BoundHead::Text {
                    output,
                    max_new_tokens,
                },
            ) => {
                let input =
                    image::RgbImage::from_raw(image.width, image.height, image.data.clone())
                        .expect("validated by the caller's observation check");
                let prompt = text_baseline::slot_prompt(query, output);
                let generation = model.generate(&input, &prompt, max_new_tokens)?;
                reading.readout_s = started.elapsed().as_secs_f64();
                // Qwen2.5-VL answers in pixels of its resized input.
                let p = model.preprocessor();
                let (rh, rw) = smart_resize(
                    image.height,
                    image.width,
                    p.factor(),
                    p.min_pixels,
                    p.max_pixels,
                )?;
                fill_text(&mut reading, &generation.text, (rw, rh), slot);
                reading.text = Some(generation.text);
            }
            (Model::Qwen(_), BoundHead::Typed { .. }) => {
                unreachable!("bind_text_only binds only text heads on qwen2_5_vl")
            }
        }
        Ok(reading)
    }
}

/// A point slot reads a heatmap through its peak and a trajectory slot the
/// whole trajectory; the contracts crate allows no other pairing.
fn fill_typed(reading: &mut Reading, prediction: Prediction) {
    let f = |p: [f32; 2]| [f64::from(p[0]), f64::from(p[1])];
    match prediction {
        Prediction::Point(p) => reading.point = Some(f(p)),
        Prediction::Heatmap { logits, peak } => {
            let height = logits.len();
            let width = logits.first().map_or(0, Vec::len);
            reading.heatmap = Some(Heatmap {
                height,
                width,
                data: logits.concat(),
            });
            reading.point = Some(f(peak));
        }
        Prediction::Trajectory(t) => {
            let t: Vec<[f64; 2]> = t.into_iter().map(f).collect();
            reading.point = t.last().copied();
            reading.trajectory = Some(t);
        }
    }
}

fn fill_text(reading: &mut Reading, text: &str, (w, h): (u32, u32), slot: &Slot) {
    let points = match text_baseline::parse(text) {
        Parsed::Points { points, .. } => points,
        Parsed::Failed(why) => {
            reading.failure = Some(format!("text answer did not parse ({why:?})"));
            return;
        }
    };
    let normalized: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [p[0] / f64::from(w - 1), p[1] / f64::from(h - 1)])
        .collect();
    if let Some((p, n)) = points
        .iter()
        .zip(&normalized)
        .find(|(_, n)| !(0.0..=1.0).contains(&n[0]) || !(0.0..=1.0).contains(&n[1]))
    {
        reading.failure = Some(format!(
            "text point ({}, {}) lies outside the {w}x{h} input image (normalized {:?})",
            p[0], p[1], n
        ));
        return;
    }
    if slot.consumes == GeometryKind::Trajectory {
        reading.point = normalized.last().copied();
        reading.trajectory = Some(normalized);
    } else {
        // Embodied-R1's point answers may list several; the first is the target.
        reading.point = normalized.first().copied();
    }
}

fn head_error(head: &str, message: String) -> RunnerError {
    RunnerError::Head {
        head: head.to_string(),
        message,
    }
}

/// The observation at the embedded backbone's input size.
fn embedded_input(model: &GroundingModel, image: &RgbImage) -> Result<image::RgbImage> {
    let c = &model.config().backbone;
    let small = image.resized_area(c.image_width, c.image_height)?;
    Ok(
        image::RgbImage::from_raw(c.image_width, c.image_height, small.data)
            .expect("resized_area returns width * height * 3 bytes"),
    )
}

/// On Qwen2.5-VL only text heads run: the typed heads of this project are
/// trained on the embedded backbone's hidden states.
fn bind_text_only(name: &str, spec: &HeadSpec) -> Result<BoundHead> {
    match spec {
        HeadSpec::Text {
            output,
            max_new_tokens,
            lora: None,
        } => Ok(BoundHead::Text {
            output: *output,
            max_new_tokens: *max_new_tokens as usize,
        }),
        HeadSpec::Text { lora: Some(l), .. } => Err(head_error(
            name,
            format!("lora `{l}`: no LoRA states are shipped for qwen2_5_vl"),
        )),
        other => Err(head_error(
            name,
            format!(
                "a `{}` head needs head weights trained on qwen2_5_vl hidden states, which are not shipped; on this backbone `pvla run` reads `text` heads (the Embodied-R1 baseline)",
                other.kind()
            ),
        )),
    }
}

/// Check a pipeline head against the model and decide how to read it.
fn bind(model: &GroundingModel, name: &str, spec: &HeadSpec) -> Result<BoundHead> {
    let cfg = model.config();
    let lora = |lora: Option<&str>| -> Result<Option<Expert>> {
        lora.map(|l| {
            Expert::parse(l)
                .ok()
                .filter(|e| cfg.experts.contains(e))
                .ok_or_else(|| {
                    head_error(
                        name,
                        format!(
                            "lora `{l}` is not a LoRA state of this model (it has {})",
                            names(&cfg.experts)
                        ),
                    )
                })
        })
        .transpose()
    };
    let expert = |e: Expert| -> Result<Expert> {
        if cfg.experts.contains(&e) {
            Ok(e)
        } else {
            Err(head_error(
                name,
                format!(
                    "the model has no trained `{e}` head (it has {})",
                    names(&cfg.experts)
                ),
            ))
        }
    };
    let queries = |q: u32| -> Result<()> {
        let have = cfg.adapter.queries;
        if q as usize == have {
            Ok(())
        } else {
            Err(head_error(
                name,
                format!("queries = {q}, but the model's adapter was trained with {have} queries"),
            ))
        }
    };
    Ok(match spec {
        HeadSpec::Pointing {
            queries: q,
            lora: l,
        } => {
            queries(*q)?;
            BoundHead::Typed {
                expert: expert(Expert::Pointing)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Ofg {
            queries: q,
            lora: l,
            heatmap_height,
            heatmap_width,
        } => {
            queries(*q)?;
            let (gh, gw) = cfg.backbone.grid();
            let s = cfg.heads.ofg_upsample;
            let (mh, mw) = (gh * s, gw * s);
            if (*heatmap_height as usize, *heatmap_width as usize) != (mh, mw) {
                return Err(head_error(
                    name,
                    format!(
                        "heatmap = [{heatmap_height}, {heatmap_width}], but the model's OFG decoder emits [{mh}, {mw}]"
                    ),
                ));
            }
            BoundHead::Typed {
                expert: expert(Expert::Ofg)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Vtg { waypoints, lora: l } => {
            if *waypoints as usize != cfg.heads.waypoints {
                return Err(head_error(
                    name,
                    format!(
                        "waypoints = {waypoints}, but the model's VTG head emits {}",
                        cfg.heads.waypoints
                    ),
                ));
            }
            BoundHead::Typed {
                expert: expert(Expert::Vtg)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Attention { lora: l } => BoundHead::Typed {
            expert: expert(Expert::Attention)?,
            lora: lora(l.as_deref())?,
        },
        HeadSpec::Text {
            output,
            max_new_tokens,
            lora: l,
        } => {
            if let Some(l) = l {
                return Err(head_error(
                    name,
                    format!(
                        "lora `{l}`: the embedded backbone decodes text without LoRA (its language head was trained that way)"
                    ),
                ));
            }
            BoundHead::Text {
                output: *output,
                max_new_tokens: *max_new_tokens as usize,
            }
        }
    })
}

fn names(experts: &[Expert]) -> String {
    experts
        .iter()
        .map(|e| e.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}
