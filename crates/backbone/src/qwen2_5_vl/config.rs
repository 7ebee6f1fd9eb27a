//! The Qwen2.5-VL configuration, read from a checkpoint's `config.json`.
//!
//! Two layouts exist in the wild and both are read: the flat one of the
//! original checkpoints (Qwen2.5-VL-3B-Instruct, Embodied-R1-3B; text fields at
//! the top level, `rope_theta` and `rope_scaling = {type: "mrope",
//! mrope_section}`), and the one transformers 5.x writes (`text_config`,
//! `rope_parameters = {rope_type: "default", rope_theta, mrope_section}`).
//!
//! Every field is either used, or known to be irrelevant for inference (a
//! short documented list of metadata such as `transformers_version`). Any
//! other field, and any value this implementation does not compute (an
//! activation other than SiLU, sliding-window attention, a RoPE type other
//! than mrope/default), is an error naming the field, so a checkpoint that
//! needs something else is never run silently wrong.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use crate::error::{BackboneError, Result};

/// Top-level and `text_config` fields that do not change what inference computes:
/// checkpoint metadata, training-only settings, and the generation defaults every
/// transformers config carries (decoding options are [`super::Qwen25VlOptions`]).
const IGNORED_TOP: &[&str] = &[
    "_name_or_path",
    "_commit_hash",
    "_attn_implementation_autoset",
    "architectures",
    "model_type",
    "transformers_version",
    "torch_dtype",
    "dtype",
    "use_bfloat16",
    "initializer_range",
    "use_cache",
    "bos_token_id",
    "eos_token_id",
    "pad_token_id",
    "sep_token_id",
    "decoder_start_token_id",
    "vision_token_id",
    "attention_dropout",
    "max_window_layers",
    "max_position_embeddings",
    "sliding_window",
    "return_dict",
    "output_hidden_states",
    "output_attentions",
    "torchscript",
    "tf_legacy_loss",
    "chunk_size_feed_forward",
    "is_encoder_decoder",
    "is_decoder",
    "cross_attention_hidden_size",
    "add_cross_attention",
    "tie_encoder_decoder",
    "finetuning_task",
    "id2label",
    "label2id",
    "tokenizer_class",
    "prefix",
    "task_specific_params",
    "problem_type",
    "max_length",
    "min_length",
    "do_sample",
    "early_stopping",
    "num_beams",
    "num_beam_groups",
    "diversity_penalty",
    "temperature",
    "top_k",
    "top_p",
    "typical_p",
    "repetition_penalty",
    "length_penalty",
    "no_repeat_ngram_size",
    "encoder_no_repeat_ngram_size",
    "bad_words_ids",
    "num_return_sequences",
    "output_scores",
    "return_dict_in_generate",
    "forced_bos_token_id",
    "forced_eos_token_id",
    "remove_invalid_values",
    "exponential_decay_length_penalty",
    "suppress_tokens",
    "begin_suppress_tokens",
];

/// Text fields transformers ignores at the top level when `text_config` is present
/// (4.52-4.57 write both); they are ignored here too in that case.
const TEXT_FIELDS: &[&str] = &[
    "vocab_size",
    "hidden_size",
    "intermediate_size",
    "num_hidden_layers",
    "num_attention_heads",
    "num_key_value_heads",
    "head_dim",
    "hidden_act",
    "rms_norm_eps",
    "rope_theta",
    "rope_scaling",
    "rope_parameters",
    "use_sliding_window",
    "layer_types",
];

/// `vision_config` fields that do not change what inference on images computes
/// (besides the generic ones of [`IGNORED_TOP`]).
const IGNORED_VISION: &[&str] = &["tokens_per_second", "tie_word_embeddings"];

/// The vision tower's sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionConfig {
    /// Number of vision blocks.
    pub depth: usize,
    /// Width of the vision blocks.
    pub hidden_size: usize,
    /// FFN width of the vision blocks.
    pub intermediate_size: usize,
    /// Attention heads of the vision blocks.
    pub num_heads: usize,
    /// Input channels (3).
    pub in_channels: usize,
    /// Spatial patch side in pixels (14).
    pub patch_size: usize,
    /// Patches merged per side by the merger (2).
    pub spatial_merge_size: usize,
    /// Frames per temporal patch (2; a still image is repeated).
    pub temporal_patch_size: usize,
    /// Attention window side in pixels (112).
    pub window_size: usize,
    /// Output width of the merger (the language model's width).
    pub out_hidden_size: usize,
    /// Blocks that attend over the whole image instead of windows.
    pub fullatt_block_indexes: Vec<usize>,
    /// Base of the 2-D rotary embedding.
    pub rope_theta: f64,
}

impl VisionConfig {
    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_heads
    }

    /// Values in one flattened patch: channels x temporal patch x patch x patch.
    pub fn patch_dim(&self) -> usize {
        self.in_channels * self.temporal_patch_size * self.patch_size * self.patch_size
    }

    /// The attention window side in merged tokens.
    pub fn merged_window(&self) -> usize {
        self.window_size / self.spatial_merge_size / self.patch_size
    }
}

/// The language model's sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct TextConfig {
    /// Rows of the embedding (and LM head); may exceed the tokenizer's vocabulary.
    pub vocab_size: usize,
    /// D, the model width.
    pub hidden_size: usize,
    /// FFN width.
    pub intermediate_size: usize,
    /// Decoder layers.
    pub num_hidden_layers: usize,
    /// Query heads.
    pub num_attention_heads: usize,
    /// Key/value heads (grouped-query attention).
    pub num_key_value_heads: usize,
    /// RMSNorm epsilon.
    pub rms_norm_eps: f64,
    /// RoPE base.
    pub rope_theta: f64,
    /// How the rotary frequencies split over (temporal, height, width); sums to head_dim / 2.
    pub mrope_section: Vec<usize>,
    /// Whether the LM head is the embedding matrix.
    pub tie_word_embeddings: bool,
}

impl TextConfig {
    /// Width of one attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
}

/// The whole model's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Qwen25VlConfig {
    /// The language model.
    pub text: TextConfig,
    /// The vision tower.
    pub vision: VisionConfig,
    /// `<|image_pad|>`, one per merged visual token.
    pub image_token_id: u32,
    /// `<|video_pad|>` (videos are not supported; kept to check the tokenizer).
    pub video_token_id: u32,
    /// `<|vision_start|>`.
    pub vision_start_token_id: u32,
    /// `<|vision_end|>`.
    pub vision_end_token_id: u32,
}

/// Reads fields of one JSON object, remembering which were consumed.
struct Fields<'a> {
    file: &'a Path,
    prefix: String,
    map: &'a Map<String, Value>,
    used: BTreeSet<String>,
}

impl<'a> Fields<'a> {
    fn new(file: &'a Path, prefix: &str, map: &'a Map<String, Value>) -> Self {
        Self {
            file,
            prefix: prefix.to_string(),
            map,
            used: BTreeSet::new(),
        }
    }

    fn path(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }

    fn error(&self, name: &str, message: String) -> BackboneError {
        BackboneError::Format {
            path: self.file.to_path_buf(),
            message: format!("field `{}` {message}", self.path(name)),
        }
    }

    fn get(&mut self, name: &str) -> Option<&'a Value> {
        let v = self.map.get(name);
        if v.is_some() {
            self.used.insert(name.to_string());
        }
        v
    }

    fn required(&mut self, name: &str) -> Result<&'a Value> {
        self.get(name)
            .ok_or_else(|| self.error(name, "is missing".into()))
    }

    fn usize(&mut self, name: &str) -> Result<usize> {
        let v = self.required(name)?;
        v.as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| self.error(name, format!("= {v} is not a non-negative integer")))
    }

    fn usize_or(&mut self, name: &str, default: usize) -> Result<usize> {
        if self.map.contains_key(name) {
            self.usize(name)
        } else {
            Ok(default)
        }
    }

    fn u32(&mut self, name: &str) -> Result<u32> {
        let n = self.usize(name)?;
        u32::try_from(n).map_err(|_| self.error(name, format!("= {n} does not fit a token id")))
    }

    fn f64(&mut self, name: &str) -> Result<f64> {
        let v = self.required(name)?;
        v.as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| self.error(name, format!("= {v} is not a finite number")))
    }

    fn bool_or(&mut self, name: &str, default: bool) -> Result<bool> {
        match self.get(name) {
            None | Some(Value::Null) => Ok(default),
            Some(Value::Bool(b)) => Ok(*b),
            Some(v) => Err(self.error(name, format!("= {v} is not a boolean"))),
        }
    }

    fn usize_list(&mut self, name: &str) -> Result<Vec<usize>> {
        let v = self.required(name)?;
        v.as_array()
            .and_then(|a| {
                a.iter()
                    .map(|x| x.as_u64().map(|n| n as usize))
                    .collect::<Option<Vec<_>>>()
            })
            .ok_or_else(|| self.error(name, format!("= {v} is not a list of integers")))
    }

    /// A string field that must equal `want` when present.
    fn expect_str(&mut self, name: &str, want: &str, required: bool) -> Result<()> {
        match self.get(name) {
            None if !required => Ok(()),
            None => Err(self.error(name, "is missing".into())),
            Some(Value::String(s)) if s == want => Ok(()),
            Some(v) => Err(self.error(
                name,
                format!("= {v} is not supported (only \"{want}\" is implemented)"),
            )),
        }
    }

    /// `pruned_heads`, a generic transformers field, must be empty when present.
    fn no_pruned_heads(&mut self) -> Result<()> {
        match self.get("pruned_heads") {
            None | Some(Value::Null) => Ok(()),
            Some(Value::Object(m)) if m.is_empty() => Ok(()),
            Some(v) => Err(self.error(
                "pruned_heads",
                format!("= {v} is not supported (pruned attention heads)"),
            )),
        }
    }

    /// Fails on the first field neither consumed nor in `ignored`.
    fn finish(&self, ignored: &[&str]) -> Result<()> {
        for key in self.map.keys() {
            if !self.used.contains(key) && !ignored.contains(&key.as_str()) {
                return Err(self.error(
                    key,
                    "is not supported by this Qwen2.5-VL implementation".into(),
                ));
            }
        }
        Ok(())
    }
}

impl Qwen25VlConfig {
    /// Reads and validates `config.json`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| BackboneError::io(path.to_path_buf(), e))?;
        Self::from_json_str(&text, path)
    }

    /// Parses a `config.json` document; `path` names it in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self> {
        let root: Value = serde_json::from_str(text).map_err(|e| BackboneError::Format {
            path: path.to_path_buf(),
            message: format!("not valid JSON: {e}"),
        })?;
        let root = root.as_object().ok_or_else(|| BackboneError::Format {
            path: path.to_path_buf(),
            message: "the configuration is not a JSON object".into(),
        })?;
        let mut top = Fields::new(path, "", root);
        top.no_pruned_heads()?;
        top.expect_str("model_type", "qwen2_5_vl", false)?;
        let image_token_id = top.u32("image_token_id")?;
        let video_token_id = top.u32("video_token_id")?;
        let vision_start_token_id = top.u32("vision_start_token_id")?;
        let vision_end_token_id = top.u32("vision_end_token_id")?;
        let vision_map = object(&mut top, "vision_config")?;
        let mut vision_fields = Fields::new(path, "vision_config.", vision_map);
        vision_fields.no_pruned_heads()?;
        let vision = read_vision(&mut vision_fields)?;
        let ignored_vision: Vec<&str> = IGNORED_TOP.iter().chain(IGNORED_VISION).copied().collect();
        vision_fields.finish(&ignored_vision)?;

        let nested = root.contains_key("text_config");
        let text = match root.get("text_config") {
            Some(_) => {
                let map = object(&mut top, "text_config")?;
                let mut fields = Fields::new(path, "text_config.", map);
                fields.no_pruned_heads()?;
                let tie_default = top.bool_or("tie_word_embeddings", false)?;
                let t = read_text(&mut fields, tie_default)?;
                fields.finish(IGNORED_TOP)?;
                t
            }
            None => read_text(&mut top, false)?,
        };
        if nested {
            let ignored: Vec<&str> = IGNORED_TOP.iter().chain(TEXT_FIELDS).copied().collect();
            top.finish(&ignored)?;
        } else {
            top.finish(IGNORED_TOP)?;
        }
        let cfg = Self {
            text,
            vision,
            image_token_id,
            video_token_id,
            vision_start_token_id,
            vision_end_token_id,
        };
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks that the sizes fit together.
    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, message: String| BackboneError::Format {
            path: PathBuf::from(path),
            message: format!("field `{field}` {message}"),
        };
        let t = &self.text;
        let v = &self.vision;
        for (field, n) in [
            ("hidden_size", t.hidden_size),
            ("num_hidden_layers", t.num_hidden_layers),
            ("num_attention_heads", t.num_attention_heads),
            ("num_key_value_heads", t.num_key_value_heads),
            ("vocab_size", t.vocab_size),
            ("vision_config.depth", v.depth),
            ("vision_config.num_heads", v.num_heads),
            ("vision_config.patch_size", v.patch_size),
            ("vision_config.spatial_merge_size", v.spatial_merge_size),
            ("vision_config.temporal_patch_size", v.temporal_patch_size),
        ] {
            if n == 0 {
                return Err(bad(field, "= 0 must be at least 1".into()));
            }
        }
        if !t.hidden_size.is_multiple_of(t.num_attention_heads) {
            return Err(bad(
                "hidden_size",
                format!(
                    "= {} is not divisible by num_attention_heads = {}",
                    t.hidden_size, t.num_attention_heads
                ),
            ));
        }
        if !t.num_attention_heads.is_multiple_of(t.num_key_value_heads) {
            return Err(bad(
                "num_key_value_heads",
                format!(
                    "= {} does not divide num_attention_heads = {}",
                    t.num_key_value_heads, t.num_attention_heads
                ),
            ));
        }
        let half = t.head_dim() / 2;
        if t.mrope_section.len() != 3 || t.mrope_section.iter().sum::<usize>() != half {
            return Err(bad(
                "mrope_section",
                format!(
                    "= {:?} must be three sections summing to head_dim / 2 = {half}",
                    t.mrope_section
                ),
            ));
        }
        if !v.hidden_size.is_multiple_of(v.num_heads) || !v.head_dim().is_multiple_of(4) {
            return Err(bad(
                "vision_config.hidden_size",
                format!(
                    "= {} must split into {} heads of a width divisible by 4 (2-D rotary embedding)",
                    v.hidden_size, v.num_heads
                ),
            ));
        }
        let unit = v.spatial_merge_size * v.patch_size;
        if v.window_size == 0 || !v.window_size.is_multiple_of(unit) {
            return Err(bad(
                "vision_config.window_size",
                format!("= {} must be a positive multiple of {unit}", v.window_size),
            ));
        }
        if let Some(&i) = v.fullatt_block_indexes.iter().find(|&&i| i >= v.depth) {
            return Err(bad(
                "vision_config.fullatt_block_indexes",
                format!("contains {i}, but there are only {} blocks", v.depth),
            ));
        }
        Ok(())
    }
}

fn object<'a>(fields: &mut Fields<'a>, name: &str) -> Result<&'a Map<String, Value>> {
    let v = fields.required(name)?;
    v.as_object()
        .ok_or_else(|| fields.error(name, "is not a JSON object".into()))
}

fn read_vision(f: &mut Fields) -> Result<VisionConfig> {
    f.expect_str("hidden_act", "silu", true)?;
    let patch_size = f.usize("patch_size")?;
    // The original configs carry both names for the input channels and the patch side.
    let in_channels = if f.map.contains_key("in_chans") {
        f.usize("in_chans")?
    } else {
        f.usize_or("in_channels", 3)?
    };
    if f.map.contains_key("in_chans") && f.map.contains_key("in_channels") {
        let other = f.usize("in_channels")?;
        if other != in_channels {
            return Err(f.error("in_channels", format!("= {other} disagrees with in_chans")));
        }
    }
    if in_channels != 3 {
        return Err(f.error(
            "in_channels",
            format!("= {in_channels} is not supported (RGB images have 3)"),
        ));
    }
    let spatial = f.usize_or("spatial_patch_size", patch_size)?;
    if spatial != patch_size {
        return Err(f.error(
            "spatial_patch_size",
            format!("= {spatial} differs from patch_size = {patch_size}"),
        ));
    }
    let rope_theta = match f.get("rope_parameters") {
        None | Some(Value::Null) => 10000.0,
        Some(Value::Object(m)) => {
            let mut r = Fields::new(f.file, &format!("{}rope_parameters.", f.prefix), m);
            r.expect_str("rope_type", "axial", false)?;
            let theta = if m.contains_key("rope_theta") {
                r.f64("rope_theta")?
            } else {
                10000.0
            };
            r.finish(&[])?;
            theta
        }
        Some(v) => return Err(f.error("rope_parameters", format!("= {v} is not an object"))),
    };
    Ok(VisionConfig {
        depth: f.usize("depth")?,
        hidden_size: f.usize("hidden_size")?,
        intermediate_size: f.usize("intermediate_size")?,
        num_heads: f.usize("num_heads")?,
        in_channels,
        patch_size,
        spatial_merge_size: f.usize("spatial_merge_size")?,
        temporal_patch_size: f.usize("temporal_patch_size")?,
        window_size: f.usize("window_size")?,
        out_hidden_size: f.usize("out_hidden_size")?,
        fullatt_block_indexes: f.usize_list("fullatt_block_indexes")?,
        rope_theta,
    })
}

fn read_text(f: &mut Fields, tie_default: bool) -> Result<TextConfig> {
    f.expect_str("hidden_act", "silu", true)?;
    if f.bool_or("use_sliding_window", false)? {
        return Err(f.error(
            "use_sliding_window",
            "= true is not supported (sliding-window attention is not implemented)".into(),
        ));
    }
    if let Some(v) = f.get("layer_types")
        && !v.is_null()
    {
        let all_full = v
            .as_array()
            .is_some_and(|a| a.iter().all(|x| x.as_str() == Some("full_attention")));
        if !all_full {
            return Err(f.error(
                "layer_types",
                format!("= {v} is not supported (only \"full_attention\" layers are implemented)"),
            ));
        }
    }
    let hidden_size = f.usize("hidden_size")?;
    let num_attention_heads = f.usize("num_attention_heads")?;
    if f.map.contains_key("head_dim") {
        let hd = f.usize("head_dim")?;
        if num_attention_heads == 0 || hd * num_attention_heads != hidden_size {
            return Err(f.error(
                "head_dim",
                format!("= {hd} is not supported (must be hidden_size / num_attention_heads)"),
            ));
        }
    }
    // RoPE: `rope_parameters` (5.x) or `rope_scaling` (4.x), theta inside or beside it.
    let (rope_key, rope) = match (f.map.get("rope_parameters"), f.map.get("rope_scaling")) {
        (Some(p), Some(s)) if !p.is_null() && !s.is_null() => {
            return Err(f.error(
                "rope_scaling",
                "is given together with rope_parameters; only one is supported".into(),
            ));
        }
        (Some(p), _) if !p.is_null() => ("rope_parameters", f.get("rope_parameters")),
        (_, Some(s)) if !s.is_null() => ("rope_scaling", f.get("rope_scaling")),
        _ => {
            return Err(f.error(
                "rope_scaling",
                "is missing (mrope_section is needed)".into(),
            ));
        }
    };
    let rope = rope
        .and_then(Value::as_object)
        .ok_or_else(|| f.error(rope_key, "is not a JSON object".into()))?;
    let mut r = Fields::new(f.file, &format!("{}{rope_key}.", f.prefix), rope);
    for key in ["rope_type", "type"] {
        if let Some(v) = r.get(key) {
            match v.as_str() {
                Some("mrope") | Some("default") => {}
                _ => {
                    return Err(r.error(
                        key,
                        format!("= {v} is not supported (only \"mrope\" and \"default\")"),
                    ));
                }
            }
        }
    }
    let mrope_section = r.usize_list("mrope_section")?;
    let rope_theta = if rope.contains_key("rope_theta") {
        r.f64("rope_theta")?
    } else {
        f.f64("rope_theta")?
    };
    r.finish(&[])?;
    // A `rope_theta` beside rope_parameters must agree with it.
    if f.map.contains_key("rope_theta") {
        let outer = f.f64("rope_theta")?;
        if outer != rope_theta {
            return Err(f.error(
                "rope_theta",
                format!("= {outer} disagrees with {rope_key}.rope_theta = {rope_theta}"),
            ));
        }
    }
    Ok(TextConfig {
        vocab_size: f.usize("vocab_size")?,
        hidden_size,
        intermediate_size: f.usize("intermediate_size")?,
        num_hidden_layers: f.usize("num_hidden_layers")?,
        num_attention_heads,
        num_key_value_heads: f.usize_or("num_key_value_heads", num_attention_heads)?,
        rms_norm_eps: f.f64("rms_norm_eps")?,
        rope_theta,
        mrope_section,
        tie_word_embeddings: f.bool_or("tie_word_embeddings", tie_default)?,
    })
}
