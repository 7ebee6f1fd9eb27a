//! The typed heads of one backbone: the shared Grounding Adapter, each
//! expert's learned queries and its decoder, as parameter groups.
//!
//! [`TypedHeads`] reads a [`BatchedOutput`] (`H_mm`, `F_vis`, the key mask)
//! and knows nothing else of the backbone that produced it but two widths:
//! its hidden size and its visual channels. The embedded model
//! ([`crate::model::GroundingModel`]) pairs it with the embedded backbone;
//! any other [`pvla_backbone::Backbone`] (Qwen2.5-VL) can feed it the same
//! way, from a live encode or from hidden states computed once and cached.
//!
//! | group | file | contents |
//! |---|---|---|
//! | `adapter` | `adapter.safetensors` | the shared Grounding Adapter body |
//! | `queries.{e}` | `adapter.safetensors` | expert e's learned queries, tensor `queries.{e}` |
//! | `head.{e}` | `head_{e}.safetensors` | expert e's decoder (names in [`crate::heads`]) |
//!
//! [`save_groups`] and [`load_groups`] write and read any set of groups in
//! those files (the embedded model adds `backbone` and `lora.{e}`); loading
//! checks every tensor before it writes one.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use pvla_backbone::fingerprint::checkpoint_fingerprint;
use pvla_backbone::init::SeededVarMap;
use pvla_backbone::{BatchedOutput, Expert};
use serde::{Deserialize, Serialize};

use crate::adapter::{AdapterConfig, AdapterOutput, ExpertQueries, GroundingAdapter};
use crate::error::{GroundingError, Result};
use crate::heads::{
    HeadsConfig, OfgHead, PointingHead, VtgHead, attention_readout, attention_visual_scores,
    heatmap_peaks,
};
use crate::model::{HeadOutput, Phrasings, Prediction};

/// The file of a heads checkpoint's configuration.
pub const HEADS_FILE: &str = "heads.json";

/// `heads.json`: typed heads trained on a frozen backbone (`pvla train` with
/// `[backbone]`), beside their group files. Valid for the backbone
/// checkpoint whose fingerprint it records
/// ([`checkpoint_fingerprint`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsCheckpoint {
    /// The backbone kind.
    pub kind: String,
    /// The backbone's checkpoint directory when the heads were trained.
    pub checkpoint: PathBuf,
    /// Its fingerprint then.
    pub fingerprint: String,
    /// The adapter's sizes.
    pub adapter: AdapterConfig,
    /// The heads' sizes.
    pub heads: HeadsConfig,
    /// The experts.
    pub experts: Vec<Expert>,
    /// The query templates the heads were trained with (absent in heads
    /// from before it was recorded).
    #[serde(default, skip_serializing_if = "Phrasings::is_empty")]
    pub phrasings: Phrasings,
}

impl HeadsCheckpoint {
    /// Reads `dir/heads.json`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(HEADS_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| GroundingError::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| {
            pvla_backbone::BackboneError::Format {
                path,
                message: e.to_string(),
            }
            .into()
        })
    }

    /// Writes `dir/heads.json`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(HEADS_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| {
            pvla_backbone::BackboneError::Format {
                path: path.clone(),
                message: e.to_string(),
            }
        })?;
        std::fs::write(&path, text).map_err(|e| GroundingError::io(&path, e))
    }

    /// Reads `dir/heads.json` and its heads, over a backbone of `kind` and
    /// `widths` whose checkpoint directory is `checkpoint`: an error unless
    /// the heads were trained on that kind with the checkpoint's current
    /// fingerprint (read with `settings`).
    pub fn load_verified(
        dir: &Path,
        kind: &str,
        checkpoint: &Path,
        settings: &str,
        widths: BackboneWidths,
        device: &Device,
    ) -> Result<(Self, TypedHeads)> {
        let ckpt = Self::read(dir)?;
        let at = || dir.join(HEADS_FILE);
        if ckpt.kind != kind {
            return Err(pvla_backbone::BackboneError::Format {
                path: at(),
                message: format!(
                    "the heads were trained on a `{}` backbone, not `{kind}`",
                    ckpt.kind
                ),
            }
            .into());
        }
        let now = checkpoint_fingerprint(checkpoint, settings)?;
        if ckpt.fingerprint != now {
            return Err(pvla_backbone::BackboneError::Format {
                path: at(),
                message: format!(
                    "the heads were trained on {} with fingerprint {}, but the backbone's is {now} now: the backbone changed, retrain the heads",
                    ckpt.checkpoint.display(),
                    ckpt.fingerprint
                ),
            }.into());
        }
        let heads = TypedHeads::new(ckpt.adapter, &ckpt.heads, &ckpt.experts, widths, 0, device)?;
        load_groups(heads.groups(), dir, device)?;
        Ok((ckpt, heads))
    }
}

/// The widths of the backbone the heads read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackboneWidths {
    /// `H_mm`'s width D.
    pub hidden_size: usize,
    /// `F_vis`'s channels C.
    pub visual_channels: usize,
}

/// Adapter, queries and decoders of the configured experts.
pub struct TypedHeads {
    experts: Vec<Expert>,
    adapter: GroundingAdapter,
    queries: BTreeMap<Expert, ExpertQueries>,
    pointing: Option<PointingHead>,
    ofg: Option<OfgHead>,
    vtg: Option<VtgHead>,
    widths: BackboneWidths,
    groups: BTreeMap<String, VarMap>,
}

impl TypedHeads {
    /// Freshly initialised heads for `experts`, deterministic in `seed`
    /// (each group seeded by its name, so adding an expert leaves the others'
    /// initial weights as they were).
    pub fn new(
        adapter: AdapterConfig,
        heads: &HeadsConfig,
        experts: &[Expert],
        widths: BackboneWidths,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        heads.validate()?;
        let mut groups = BTreeMap::new();
        let mut vb = |name: String| {
            let map = VarMap::new();
            let vb = SeededVarMap::for_group(map.clone(), seed, &name).var_builder(device);
            groups.insert(name, map);
            vb
        };
        let body = GroundingAdapter::new(adapter, widths.hidden_size, vb("adapter".into()))?;
        let mut queries = BTreeMap::new();
        let (mut pointing, mut ofg, mut vtg) = (None, None, None);
        for &e in experts {
            if e.uses_adapter() {
                queries.insert(
                    e,
                    ExpertQueries::new(&adapter, e.as_str(), vb(format!("queries.{e}")))?,
                );
            }
            match e {
                Expert::Pointing => {
                    pointing = Some(PointingHead::new(
                        heads,
                        adapter.dim,
                        widths.visual_channels,
                        vb(format!("head.{e}")),
                    )?)
                }
                Expert::Ofg => {
                    ofg = Some(OfgHead::new(
                        heads,
                        adapter.dim,
                        widths.visual_channels,
                        vb(format!("head.{e}")),
                    )?)
                }
                Expert::Vtg => {
                    vtg = Some(VtgHead::new(
                        heads,
                        widths.hidden_size,
                        vb(format!("head.{e}")),
                    )?)
                }
                // The attention readout decodes the adapter's own attention: no parameters.
                Expert::Attention => {}
            }
        }
        Ok(Self {
            experts: experts.to_vec(),
            adapter: body,
            queries,
            pointing,
            ofg,
            vtg,
            widths,
            groups,
        })
    }

    /// The widths of the backbone output these heads read.
    pub fn widths(&self) -> BackboneWidths {
        self.widths
    }

    /// The experts these heads serve.
    pub fn experts(&self) -> &[Expert] {
        &self.experts
    }

    /// Parameter groups by name (`adapter`, `queries.{e}`, `head.{e}`).
    pub fn groups(&self) -> &BTreeMap<String, VarMap> {
        &self.groups
    }

    /// An error unless `e` is one of the experts.
    pub fn has(&self, e: Expert) -> Result<()> {
        if self.experts.contains(&e) {
            Ok(())
        } else {
            Err(crate::GroundingError::Unsupported(format!(
                "the model was built without the `{e}` expert (it has {:?})",
                self.experts
            )))
        }
    }

    /// The adapter readout of expert `e` (not VTG).
    pub fn adapt(&self, enc: &BatchedOutput, e: Expert) -> Result<AdapterOutput> {
        let q = self.queries.get(&e).ok_or_else(|| {
            crate::GroundingError::Unsupported(format!(
                "expert `{e}` does not read through the adapter"
            ))
        })?;
        self.adapter.forward(&enc.hidden, &enc.key_mask, q)
    }

    /// Head output of expert `e` given the encoding (the "heads-only" path given H).
    pub fn forward(&self, enc: &BatchedOutput, e: Expert) -> Result<HeadOutput> {
        self.has(e)?;
        Ok(match e {
            Expert::Pointing => {
                let a = self.adapt(enc, e)?;
                let out = self.pointing_head()?.forward(
                    &a.grounded,
                    &enc.visual_features,
                    enc.pixels.as_ref(),
                )?;
                HeadOutput::Points {
                    points: out.points,
                    heatmap: out.heatmap,
                }
            }
            Expert::Ofg => {
                let a = self.adapt(enc, e)?;
                let head = self.ofg.as_ref().ok_or_else(|| missing_head(e))?;
                HeadOutput::Heatmaps(head.forward(
                    &enc.visual_features,
                    &a.pooled,
                    enc.pixels.as_ref(),
                )?)
            }
            Expert::Vtg => {
                let head = self.vtg.as_ref().ok_or_else(|| missing_head(e))?;
                HeadOutput::Trajectories(head.forward(&enc.hidden, &enc.key_mask)?)
            }
            Expert::Attention => {
                let a = self.adapt(enc, e)?;
                HeadOutput::Attention(attention_visual_scores(
                    &a.scores,
                    enc.visual_range.clone(),
                )?)
            }
        })
    }

    /// The Pointing head (for GRPO).
    pub fn pointing_head(&self) -> Result<&PointingHead> {
        self.pointing
            .as_ref()
            .ok_or_else(|| missing_head(Expert::Pointing))
    }

    /// Turns raw head outputs into typed predictions, rejecting non-finite
    /// values; an attention readout maps its patch on the visual `grid`
    /// (rows, columns) of an `image` (width, height) to a point.
    pub fn decode(
        out: &HeadOutput,
        grid: (usize, usize),
        image: (u32, u32),
    ) -> Result<Vec<Prediction>> {
        Ok(match out {
            HeadOutput::Points { points: t, .. } => {
                pvla_backbone::ensure_finite("pointing output", t)?;
                t.to_vec2::<f32>()?
                    .into_iter()
                    .map(|p| Prediction::Point([p[0], p[1]]))
                    .collect()
            }
            HeadOutput::Heatmaps(t) => {
                let peaks = heatmap_peaks(t)?;
                t.to_vec3::<f32>()?
                    .into_iter()
                    .zip(peaks)
                    .map(|(logits, peak)| Prediction::Heatmap { logits, peak })
                    .collect()
            }
            HeadOutput::Trajectories(t) => {
                pvla_backbone::ensure_finite("VTG output", t)?;
                t.to_vec3::<f32>()?
                    .into_iter()
                    .map(|w| Prediction::Trajectory(w.into_iter().map(|p| [p[0], p[1]]).collect()))
                    .collect()
            }
            HeadOutput::Attention(t) => {
                pvla_backbone::ensure_finite("attention scores", t)?;
                attention_readout(t, grid, image)?
                    .into_iter()
                    .map(Prediction::Point)
                    .collect()
            }
        })
    }
}

fn missing_head(e: Expert) -> GroundingError {
    crate::GroundingError::Unsupported(format!("the model has no `{e}` head"))
}

/// Which file a group is stored in.
pub fn group_file(group: &str) -> String {
    if group == "adapter" || group.starts_with("queries.") {
        "adapter.safetensors".into()
    } else if let Some(e) = group.strip_prefix("head.") {
        format!("head_{e}.safetensors")
    } else if let Some(e) = group.strip_prefix("lora.") {
        format!("lora_{e}.safetensors")
    } else {
        format!("{group}.safetensors")
    }
}

/// The non-empty groups by the file that holds them.
fn files(groups: &BTreeMap<String, VarMap>) -> BTreeMap<String, Vec<&VarMap>> {
    let mut files: BTreeMap<String, Vec<&VarMap>> = BTreeMap::new();
    for (g, m) in groups {
        if !m.all_vars().is_empty() {
            files.entry(group_file(g)).or_default().push(m);
        }
    }
    files
}

/// Writes one safetensors file per part of `groups` into `dir`.
pub fn save_groups(groups: &BTreeMap<String, VarMap>, dir: &Path) -> Result<()> {
    for (file, maps) in files(groups) {
        let mut tensors: BTreeMap<String, Tensor> = BTreeMap::new();
        for m in maps {
            for (k, v) in m.data().lock().expect("var map lock poisoned").iter() {
                tensors.insert(k.clone(), v.as_tensor().clone());
            }
        }
        candle_core::safetensors::save(&tensors.into_iter().collect(), dir.join(&file))?;
    }
    Ok(())
}

/// Overwrites every parameter of `groups` from the files in `dir`; a
/// missing, mis-shaped or unknown tensor is an error naming it and the file.
pub fn load_groups(groups: &BTreeMap<String, VarMap>, dir: &Path, device: &Device) -> Result<()> {
    for (file, maps) in files(groups) {
        load_file(&dir.join(file), &maps, device)?;
    }
    Ok(())
}

/// Loads only the parts of `groups` stored in `file` (e.g. a head trained elsewhere).
pub fn load_group_file(
    groups: &BTreeMap<String, VarMap>,
    file: &Path,
    device: &Device,
) -> Result<()> {
    let name = file
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_string();
    let files = files(groups);
    let maps = files
        .get(&name)
        .ok_or_else(|| pvla_backbone::BackboneError::Unknown {
            what: "checkpoint part",
            name: name.clone(),
            known: files.keys().cloned().collect::<Vec<_>>().join(", "),
        })?;
    load_file(file, maps, device)
}

fn load_file(path: &Path, maps: &[&VarMap], device: &Device) -> Result<()> {
    let loaded = candle_core::safetensors::load(path, device).map_err(|e| {
        pvla_backbone::BackboneError::Format {
            path: path.to_path_buf(),
            message: format!("cannot read safetensors: {e}"),
        }
    })?;
    let mut known = BTreeSet::new();
    // Check everything before writing anything, so a bad file leaves the model untouched.
    let mut updates = Vec::new();
    for m in maps {
        let data = m.data().lock().expect("var map lock poisoned");
        for (name, var) in data.iter() {
            known.insert(name.clone());
            let t =
                loaded
                    .get(name)
                    .ok_or_else(|| pvla_backbone::BackboneError::MissingTensor {
                        file: PathBuf::from(path),
                        tensor: name.clone(),
                    })?;
            if t.dims() != var.dims() {
                return Err(pvla_backbone::BackboneError::TensorShape {
                    file: PathBuf::from(path),
                    tensor: name.clone(),
                    got: t.dims().to_vec(),
                    expected: var.dims().to_vec(),
                }
                .into());
            }
            updates.push((var.clone(), t.to_dtype(var.dtype())?));
        }
    }
    if let Some(extra) = loaded.keys().find(|k| !known.contains(*k)) {
        return Err(GroundingError::UnexpectedTensor {
            file: PathBuf::from(path),
            tensor: extra.clone(),
        });
    }
    for (var, t) in updates {
        var.set(&t)?;
    }
    Ok(())
}
