//! What a run trains: the embedded model end to end, or typed heads over a
//! frozen Hugging Face backbone read through the feature cache.
//!
//! [`Learner`] is what the stage loop, GRPO and the evaluation need of a
//! model: its parameter groups, its typed heads and the encoding of a batch
//! for an expert. Two implement it:
//!
//! * [`GroundingModel`]: the embedded backbone, its LoRA and the heads, every
//!   group trainable, encodings live (and differentiable through the
//!   backbone and the expert's LoRA when a stage trains them);
//! * [`FrozenHeads`]: Qwen2.5-VL (Embodied-R1, NORA-1.5) frozen as in the
//!   paper, with the adapter, queries and heads on top. The backbone's
//!   hidden states of each (sample image, query) are computed once and kept
//!   in a [`FeatureCache`] keyed by the checkpoint's fingerprint, so every
//!   stage after the first pass runs from disk. Only the heads' groups
//!   exist: a stage naming `backbone` or `lora` is refused by name, and the
//!   text baseline on such a backbone is the released model itself
//!   (`examples/embodied_r1_text.toml`), not something trained here.
//!
//! A frozen run's checkpoint is `heads.json`
//! ([`pvla_grounding::typed::HeadsCheckpoint`]: the backbone's kind,
//! checkpoint directory and fingerprint, and the heads' sizes) beside the
//! heads' group files; loading it refuses a backbone checkpoint whose
//! fingerprint changed. `pvla run` reads the same directory as a pipeline's
//! `[backbone] heads`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::Device;
use candle_nn::VarMap;
use pvla_backbone::fingerprint::checkpoint_fingerprint;
use pvla_backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_backbone::{Backbone, BackboneOutput, BatchedOutput, Expert};
use pvla_grounding::adapter::AdapterConfig;
use pvla_grounding::heads::HeadsConfig;
use pvla_grounding::model::GroundingModel;
use pvla_grounding::typed::{BackboneWidths, HeadsCheckpoint, TypedHeads, save_groups};
use serde::{Deserialize, Serialize};

use crate::dataset::Sample;
use crate::error::{Result, TrainingError};
use crate::features::FeatureCache;
use crate::objective::{prompts, query};

/// A model the trainer and the evaluation drive.
pub trait Learner {
    /// Parameter groups by name.
    fn groups(&self) -> &BTreeMap<String, VarMap>;
    /// The device of the parameters.
    fn device(&self) -> &Device;
    /// The typed heads.
    fn heads(&self) -> &TypedHeads;
    /// The heads' sizes.
    fn heads_config(&self) -> &HeadsConfig;
    /// The adapter's sizes.
    fn adapter_config(&self) -> &AdapterConfig;
    /// `batch`'s queries for expert `e`, encoded; `through` keeps the graph
    /// through the backbone and `e`'s LoRA (where the model has them).
    fn encode(&self, batch: &[&Sample], e: Expert, through: bool) -> Result<BatchedOutput>;
    /// The side in sample pixels of one visual token's patch (for the
    /// per-size scores of the evaluation).
    fn patch_px(&self) -> usize;
    /// Writes the checkpoint into `dir`.
    fn save(&self, dir: &Path) -> Result<()>;
    /// The embedded model, for what only it has (the text baseline).
    fn embedded(&self) -> Option<&GroundingModel>;

    /// Total parameter count per group.
    fn parameter_counts(&self) -> BTreeMap<String, usize> {
        self.groups()
            .iter()
            .map(|(k, m)| (k.clone(), m.all_vars().iter().map(|v| v.elem_count()).sum()))
            .collect()
    }
}

impl Learner for GroundingModel {
    fn groups(&self) -> &BTreeMap<String, VarMap> {
        GroundingModel::groups(self)
    }

    fn device(&self) -> &Device {
        GroundingModel::device(self)
    }

    fn heads(&self) -> &TypedHeads {
        GroundingModel::heads(self)
    }

    fn heads_config(&self) -> &HeadsConfig {
        &self.config().heads
    }

    fn adapter_config(&self) -> &AdapterConfig {
        &self.config().adapter
    }

    fn encode(&self, batch: &[&Sample], e: Expert, through: bool) -> Result<BatchedOutput> {
        let images: Vec<_> = batch.iter().map(|s| &s.image).collect();
        let ps = prompts(batch, e)?;
        let pr: Vec<&str> = ps.iter().map(String::as_str).collect();
        let mut enc = GroundingModel::encode(self, &images, &pr, e)?;
        if !through {
            enc.hidden = enc.hidden.detach();
            enc.visual_features = enc.visual_features.detach();
        }
        Ok(enc)
    }

    fn patch_px(&self) -> usize {
        self.config().backbone.patch_size
    }

    fn save(&self, dir: &Path) -> Result<()> {
        Ok(GroundingModel::save(self, dir)?)
    }

    fn embedded(&self) -> Option<&GroundingModel> {
        Some(self)
    }
}

/// `[backbone]` of a training config: the frozen backbone the heads read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrozenBackboneConfig {
    /// The backbone kind (`qwen2_5_vl`).
    pub kind: String,
    /// Its Hugging Face checkpoint directory (relative to the config file).
    pub checkpoint: PathBuf,
    /// Where the hidden states are cached (default: `<out>/features`).
    #[serde(default)]
    pub cache: Option<PathBuf>,
}

/// The backbone kinds a frozen run can read.
const FROZEN_KINDS: &[&str] = &["qwen2_5_vl"];

/// Typed heads over a frozen backbone, fed from the feature cache.
pub struct FrozenHeads {
    cfg: HeadsCheckpoint,
    backbone: Qwen25Vl,
    heads: TypedHeads,
    cache: FeatureCache,
    device: Device,
}

fn open_backbone(kind: &str, checkpoint: &Path, device: &Device) -> Result<Qwen25Vl> {
    if !FROZEN_KINDS.contains(&kind) {
        return Err(pvla_backbone::BackboneError::Unknown {
            what: "frozen backbone kind",
            name: kind.to_string(),
            known: FROZEN_KINDS.join(", "),
        }
        .into());
    }
    Ok(open_qwen2_5_vl(
        checkpoint,
        Qwen25VlOptions {
            device: device.clone(),
            ..Qwen25VlOptions::default()
        },
    )?)
}

impl FrozenHeads {
    /// Fresh heads (deterministic in `seed`) over the backbone of `backbone`,
    /// caching its states in `cache_dir`.
    pub fn new(
        backbone: &FrozenBackboneConfig,
        adapter: AdapterConfig,
        heads: &HeadsConfig,
        experts: &[Expert],
        seed: u64,
        cache_dir: &Path,
        device: &Device,
    ) -> Result<Self> {
        if heads.ofg_pixel_channels > 0 {
            return Err(TrainingError::config(
                "model.heads.ofg_pixel_channels",
                heads.ofg_pixel_channels,
                "the OFG pixel skip reads a fixed-size input image, which a frozen backbone that resizes each image itself does not have; set it to 0",
            ));
        }
        let model = open_backbone(&backbone.kind, &backbone.checkpoint, device)?;
        let fingerprint =
            checkpoint_fingerprint(&backbone.checkpoint, &model.fingerprint_settings())?;
        let typed = TypedHeads::new(
            adapter,
            heads,
            experts,
            BackboneWidths {
                hidden_size: model.hidden_size(),
                visual_channels: model.visual_channels(),
            },
            seed,
            device,
        )?;
        Ok(Self {
            cfg: HeadsCheckpoint {
                kind: backbone.kind.clone(),
                checkpoint: backbone.checkpoint.clone(),
                fingerprint: fingerprint.clone(),
                adapter,
                heads: *heads,
                experts: experts.to_vec(),
                // Trained on `QueryTarget::query`'s templates.
                phrasings: pvla_grounding::model::Phrasings::trained(),
            },
            backbone: model,
            heads: typed,
            cache: FeatureCache::open(cache_dir, &fingerprint, device)?,
            device: device.clone(),
        })
    }

    /// Reads a checkpoint written by [`Learner::save`], caching in
    /// `cache_dir`; the backbone's checkpoint must be the one the heads were
    /// trained on.
    pub fn load(dir: &Path, cache_dir: &Path, device: &Device) -> Result<Self> {
        let recorded = HeadsCheckpoint::read(dir)?;
        let model = open_backbone(&recorded.kind, &recorded.checkpoint, device)?;
        let (cfg, typed) = HeadsCheckpoint::load_verified(
            dir,
            &recorded.kind,
            &recorded.checkpoint,
            &model.fingerprint_settings(),
            BackboneWidths {
                hidden_size: model.hidden_size(),
                visual_channels: model.visual_channels(),
            },
            device,
        )?;
        Ok(Self {
            cache: FeatureCache::open(cache_dir, &cfg.fingerprint, device)?,
            cfg,
            backbone: model,
            heads: typed,
            device: device.clone(),
        })
    }

    /// The configuration `heads.json` holds.
    pub fn config(&self) -> &HeadsCheckpoint {
        &self.cfg
    }

    /// The feature cache (its hit and miss counts).
    pub fn cache(&self) -> &FeatureCache {
        &self.cache
    }
}

impl Learner for FrozenHeads {
    fn groups(&self) -> &BTreeMap<String, VarMap> {
        self.heads.groups()
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn heads(&self) -> &TypedHeads {
        &self.heads
    }

    fn heads_config(&self) -> &HeadsConfig {
        &self.cfg.heads
    }

    fn adapter_config(&self) -> &AdapterConfig {
        &self.cfg.adapter
    }

    /// From the cache; the backbone is frozen, so `through` changes nothing.
    fn encode(&self, batch: &[&Sample], e: Expert, _through: bool) -> Result<BatchedOutput> {
        self.heads.has(e)?;
        let outs = batch
            .iter()
            .map(|s| {
                self.cache
                    .encode(&self.backbone, &s.image, &query(s, Some(e))?)
            })
            .collect::<Result<Vec<BackboneOutput>>>()?;
        Ok(BackboneOutput::batch(&outs)?)
    }

    fn patch_px(&self) -> usize {
        self.backbone.preprocessor().factor() as usize
    }

    fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| TrainingError::io(dir, e))?;
        self.cfg.write(dir)?;
        Ok(save_groups(self.heads.groups(), dir)?)
    }

    fn embedded(&self) -> Option<&GroundingModel> {
        None
    }
}
