//! The grounding model: the embedded backbone with its per-expert LoRA, and
//! the typed heads ([`crate::typed::TypedHeads`]: the shared adapter,
//! per-expert queries and decoders) that read it.
//!
//! Parameters live in named groups, one `VarMap` each, so that training can
//! freeze by group and checkpoints keep each part in its own file:
//!
//! | group | file | contents |
//! |---|---|---|
//! | `backbone` | `backbone.safetensors` | vision tower, multimodal transformer, LM head |
//! | `adapter` | `adapter.safetensors` | the shared Grounding Adapter body |
//! | `queries.{e}` | `adapter.safetensors` | expert e's learned queries, tensor `queries.{e}` |
//! | `head.{e}` | `head_{e}.safetensors` | expert e's decoder (names in [`crate::heads`]) |
//! | `lora.{e}` | `lora_{e}.safetensors` | expert e's LoRA (names in [`crate::lora`]) |
//! | `lora.text` | `lora_text.safetensors` | the text baseline's LoRA, when `text_lora` |
//!
//! `model.json` holds the [`ModelConfig`] and `tokenizer.json` the vocabulary.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use image::RgbImage;
use pvla_contracts::template::{
    BUILTIN_VARIABLES, DEFAULT_PICK_TEMPLATE, DEFAULT_PLACE_TEMPLATE, QueryTemplate, QueryValues,
};
use serde::{Deserialize, Serialize};

use crate::adapter::{AdapterConfig, AdapterOutput};
use crate::error::{GroundingError, Result};
use crate::heads::{HeadsConfig, PointingHead};
use crate::typed::{BackboneWidths, TypedHeads, load_group_file, load_groups, save_groups};
use pvla_backbone::embedded::{EmbeddedBackbone, EmbeddedConfig};
use pvla_backbone::init::SeededVarMap;
use pvla_backbone::tokenizer::Tokenizer;
use pvla_backbone::{Backbone, BatchedOutput, Expert};

/// Everything needed to rebuild a model's structure (`model.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The embedded backbone's sizes.
    #[serde(default)]
    pub backbone: EmbeddedConfig,
    /// The adapter's sizes.
    #[serde(default)]
    pub adapter: AdapterConfig,
    /// The heads' sizes.
    #[serde(default)]
    pub heads: HeadsConfig,
    /// The experts the model carries.
    #[serde(default = "all_experts")]
    pub experts: Vec<Expert>,
    /// The text-coordinate baseline decodes through a LoRA state of its own
    /// (group `lora.text`), which a text stage can train after the typed
    /// experts' stages have rewritten the base weights; without it the
    /// baseline decodes with the base weights.
    #[serde(default)]
    pub text_lora: bool,
    /// The query templates the heads were trained with (written by
    /// [`GroundingModel::save`]; empty in a checkpoint from before it).
    #[serde(default, skip_serializing_if = "Phrasings::is_empty")]
    pub phrasings: Phrasings,
}

/// One phrasing of the two slots' queries: a PICK and a PLACE template.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlotPhrasing {
    pub pick: String,
    pub place: String,
}

impl SlotPhrasing {
    /// The paper's `T_pick` and `T_place`, the pipeline's default templates.
    pub fn paper() -> SlotPhrasing {
        SlotPhrasing {
            pick: DEFAULT_PICK_TEMPLATE.to_string(),
            place: DEFAULT_PLACE_TEMPLATE.to_string(),
        }
    }
}

/// The slot query templates a model's heads were trained with, by the slot
/// they serve: what `pvla check` holds a pipeline's templates against (a
/// model reads the words it was trained on; a template of none of these
/// is a phrasing it has not seen).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phrasings {
    /// The PICK slot's (the OFG head's) templates.
    #[serde(default)]
    pub pick: Vec<String>,
    /// The PLACE slot's (the Pointing head's) templates.
    #[serde(default)]
    pub place: Vec<String>,
}

impl Phrasings {
    /// What this crate's training queries are: [`QueryTarget::query`]
    /// renders the paper's two templates, and nothing else.
    pub fn trained() -> Phrasings {
        Phrasings {
            pick: vec![DEFAULT_PICK_TEMPLATE.to_string()],
            place: vec![DEFAULT_PLACE_TEMPLATE.to_string()],
        }
    }

    pub fn is_empty(&self) -> bool {
        self.pick.is_empty() && self.place.is_empty()
    }

    /// The templates `expert`'s head was trained with: OFG the PICK ones,
    /// Pointing the PLACE ones, the attention readout both (it serves
    /// either slot); none for VTG, whose query is the instruction.
    pub fn of(&self, expert: Expert) -> Vec<&str> {
        let (pick, place) = (self.pick.iter(), self.place.iter());
        match expert {
            Expert::Ofg => pick.map(String::as_str).collect(),
            Expert::Pointing => place.map(String::as_str).collect(),
            Expert::Attention => pick.chain(place).map(String::as_str).collect(),
            Expert::Vtg => Vec::new(),
        }
    }
}

fn all_experts() -> Vec<Expert> {
    Expert::ALL.to_vec()
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            backbone: EmbeddedConfig::default(),
            adapter: AdapterConfig::default(),
            heads: HeadsConfig::default(),
            experts: all_experts(),
            text_lora: false,
            phrasings: Phrasings::default(),
        }
    }
}

/// What a query asks a head to locate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QueryTarget {
    /// The source's functional contact point (the PICK slot).
    Pick,
    /// The placement point on the goal (the PLACE slot).
    Place,
    /// The source object's path over the task (a trajectory slot).
    Trace,
}

impl QueryTarget {
    /// The query text: the paper's `T_pick(instruction, source)` and
    /// `T_place(instruction, goal)`, which are the pipeline's default `pick`
    /// and `place` slot templates (so a model trained here reads the queries a
    /// default contract builds), or the bare instruction for a trace.
    pub fn query(self, instruction: &str, source: &str, goal: &str) -> Result<String> {
        self.phrased(&SlotPhrasing::paper(), (instruction, source, goal))
    }

    /// The query in `phrasing` (its PICK or PLACE template, any of the
    /// builtin variables) for `(instruction, source, goal)`; a trace's is
    /// the instruction whatever the phrasing.
    pub fn phrased(
        self,
        phrasing: &SlotPhrasing,
        (instruction, source, goal): (&str, &str, &str),
    ) -> Result<String> {
        let template = match self {
            QueryTarget::Pick => phrasing.pick.as_str(),
            QueryTarget::Place => phrasing.place.as_str(),
            QueryTarget::Trace => return Ok(instruction.to_string()),
        };
        let fields = BTreeMap::from([
            ("source".to_string(), source.to_string()),
            ("goal".to_string(), goal.to_string()),
        ]);
        let t = QueryTemplate::parse(template, &BUILTIN_VARIABLES)?;
        Ok(t.render(&QueryValues::new(instruction, &fields))?)
    }

    /// The target expert `e` learns from the sample with id `id`: OFG the
    /// pick, Pointing the place, VTG the trace; the attention readout and the
    /// text baseline serve either slot in the ablations, so they alternate
    /// (even ids pick, odd ids place).
    pub fn for_expert(e: Option<Expert>, id: u32) -> QueryTarget {
        match e {
            Some(Expert::Ofg) => QueryTarget::Pick,
            Some(Expert::Pointing) => QueryTarget::Place,
            Some(Expert::Vtg) => QueryTarget::Trace,
            Some(Expert::Attention) | None if id.is_multiple_of(2) => QueryTarget::Pick,
            Some(Expert::Attention) | None => QueryTarget::Place,
        }
    }
}

/// A typed prediction of one expert for one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Prediction {
    /// A normalized point (Pointing, attention readout).
    Point([f32; 2]),
    /// Heatmap logits [H_o][W_o] and their normalized peak (OFG).
    Heatmap {
        logits: Vec<Vec<f32>>,
        peak: [f32; 2],
    },
    /// Normalized waypoints (VTG).
    Trajectory(Vec<[f32; 2]>),
}

impl Prediction {
    /// The point a slot would consume: the point, the peak, or the final waypoint.
    pub fn point(&self) -> [f32; 2] {
        match self {
            Prediction::Point(p) => *p,
            Prediction::Heatmap { peak, .. } => *peak,
            Prediction::Trajectory(t) => t[t.len() - 1],
        }
    }
}

/// The raw head output of a batch.
#[derive(Debug, Clone)]
pub enum HeadOutput {
    /// [B, 2], and on Pointing's pixel path the heatmap logits [B, H_o, W_o]
    /// they were read from.
    Points {
        points: Tensor,
        heatmap: Option<Tensor>,
    },
    /// [B, H_o, W_o] logits.
    Heatmaps(Tensor),
    /// [B, T, 2].
    Trajectories(Tensor),
    /// [B, n_vis] attention scores of the readout query.
    Attention(Tensor),
}

/// The embedded backbone, its LoRA and the typed heads, with their parameter groups.
pub struct GroundingModel {
    cfg: ModelConfig,
    backbone: EmbeddedBackbone,
    heads: TypedHeads,
    groups: BTreeMap<String, VarMap>,
    device: Device,
}

impl GroundingModel {
    /// A freshly initialised model, deterministic in `seed`.
    pub fn new(cfg: ModelConfig, tokenizer: Tokenizer, seed: u64, device: &Device) -> Result<Self> {
        let mut groups = BTreeMap::new();
        let mut vb = |name: String| {
            let map = VarMap::new();
            let vb = SeededVarMap::for_group(map.clone(), seed, &name).var_builder(device);
            groups.insert(name, map);
            vb
        };
        let lora_vbs: Vec<_> = cfg
            .experts
            .iter()
            .map(|e| (*e, vb(format!("lora.{e}"))))
            .collect();
        let text_lora_vb = cfg.text_lora.then(|| vb("lora.text".into()));
        let backbone = EmbeddedBackbone::new(
            cfg.backbone.clone(),
            tokenizer,
            vb("backbone".into()),
            &lora_vbs,
            text_lora_vb,
        )?;
        cfg.heads.validate()?;
        if cfg.heads.ofg_pixel_channels > 0 {
            let (gh, gw) = cfg.backbone.grid();
            let s = cfg.heads.ofg_upsample;
            let (ih, iw) = (
                cfg.backbone.image_height as usize,
                cfg.backbone.image_width as usize,
            );
            if ih % (gh * s) != 0 || iw % (gw * s) != 0 {
                return Err(GroundingError::config(
                    "heads.ofg_pixel_channels",
                    cfg.heads.ofg_pixel_channels,
                    &format!(
                        "a pixel skip needs the {iw}x{ih} input to be a multiple of the {}x{} heatmap",
                        gw * s,
                        gh * s
                    ),
                ));
            }
        }
        let heads = TypedHeads::new(
            cfg.adapter,
            &cfg.heads,
            &cfg.experts,
            BackboneWidths {
                hidden_size: backbone.hidden_size(),
                visual_channels: backbone.visual_channels(),
            },
            seed,
            device,
        )?;
        // One map of every group; the heads' maps are shared handles.
        for (name, map) in heads.groups() {
            groups.insert(name.clone(), map.clone());
        }
        Ok(Self {
            cfg,
            backbone,
            heads,
            groups,
            device: device.clone(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// The backbone.
    pub fn backbone(&self) -> &EmbeddedBackbone {
        &self.backbone
    }

    /// The typed heads.
    pub fn heads(&self) -> &TypedHeads {
        &self.heads
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Parameter groups by name.
    pub fn groups(&self) -> &BTreeMap<String, VarMap> {
        &self.groups
    }

    /// Encodes a batch with expert `e`'s LoRA state.
    pub fn encode(
        &self,
        images: &[&RgbImage],
        prompts: &[&str],
        e: Expert,
    ) -> Result<BatchedOutput> {
        self.heads.has(e)?;
        Ok(self.backbone.encode_batch(images, prompts, Some(e))?)
    }

    /// The adapter readout of expert `e` (not VTG).
    pub fn adapt(&self, enc: &BatchedOutput, e: Expert) -> Result<AdapterOutput> {
        self.heads.adapt(enc, e)
    }

    /// Head output of expert `e` given the encoding (the "heads-only" path given H).
    pub fn heads_forward(&self, enc: &BatchedOutput, e: Expert) -> Result<HeadOutput> {
        self.heads.forward(enc, e)
    }

    /// The Pointing head (for GRPO).
    pub fn pointing_head(&self) -> Result<&PointingHead> {
        self.heads.pointing_head()
    }

    /// Typed predictions of a batch.
    pub fn predict(
        &self,
        images: &[&RgbImage],
        prompts: &[&str],
        e: Expert,
    ) -> Result<Vec<Prediction>> {
        let enc = self.encode(images, prompts, e)?;
        self.decode(&self.heads_forward(&enc, e)?)
    }

    /// Typed predictions of head `e` with the backbone run under `lora`'s
    /// LoRA state (`None`: the backbone alone), as a pipeline's
    /// `[heads.<name>] lora` asks. [`GroundingModel::predict`] is the trained
    /// pairing, `lora = Some(e)`.
    pub fn predict_with_lora(
        &self,
        images: &[&RgbImage],
        prompts: &[&str],
        e: Expert,
        lora: Option<Expert>,
    ) -> Result<Vec<Prediction>> {
        self.heads.has(e)?;
        if let Some(l) = lora {
            self.heads.has(l)?;
        }
        let enc = self.backbone.encode_batch(images, prompts, lora)?;
        self.decode(&self.heads_forward(&enc, e)?)
    }

    /// Turns raw head outputs into typed predictions, rejecting non-finite values.
    pub fn decode(&self, out: &HeadOutput) -> Result<Vec<Prediction>> {
        let c = &self.cfg.backbone;
        TypedHeads::decode(out, c.grid(), (c.image_width, c.image_height))
    }

    /// Writes `model.json`, `tokenizer.json` and one safetensors file per part into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| GroundingError::io(dir, e))?;
        // The heads were trained on `QueryTarget::query`'s templates: the
        // checkpoint says so.
        let config = ModelConfig {
            phrasings: Phrasings::trained(),
            ..self.cfg.clone()
        };
        let json = serde_json::to_string_pretty(&config).map_err(|e| {
            pvla_backbone::BackboneError::Format {
                path: dir.join("model.json"),
                message: e.to_string(),
            }
        })?;
        std::fs::write(dir.join("model.json"), json)
            .map_err(|e| GroundingError::io(dir.join("model.json"), e))?;
        self.backbone
            .tokenizer()
            .save(&dir.join("tokenizer.json"))?;
        save_groups(&self.groups, dir)
    }

    /// Reads a model saved by [`GroundingModel::save`].
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let path = dir.join("model.json");
        let text = std::fs::read_to_string(&path).map_err(|e| GroundingError::io(&path, e))?;
        let cfg: ModelConfig =
            serde_json::from_str(&text).map_err(|e| pvla_backbone::BackboneError::Format {
                path: path.clone(),
                message: e.to_string(),
            })?;
        let tok = Tokenizer::load(&dir.join("tokenizer.json"))?;
        let model = Self::new(cfg, tok, 0, device)?;
        model.load_weights(dir)?;
        Ok(model)
    }

    /// Overwrites every parameter from the files in `dir`; a missing, mis-shaped or
    /// unknown tensor is an error naming it and the file.
    pub fn load_weights(&self, dir: &Path) -> Result<()> {
        load_groups(&self.groups, dir, &self.device)
    }

    /// Loads only the parts stored in `file` (e.g. a head trained elsewhere).
    pub fn load_part(&self, file: &Path) -> Result<()> {
        load_group_file(&self.groups, file, &self.device)
    }
}
