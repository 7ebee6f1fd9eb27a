//! Qwen2.5-VL in candle: the backbone of Embodied-R1, NORA and NORA-1.5.
//!
//! [`open_qwen2_5_vl`] loads a Hugging Face checkpoint directory
//! (`config.json`, `tokenizer.json`, sharded or single safetensors,
//! optionally `preprocessor_config.json`) into a [`Qwen25Vl`], which
//! implements [`Backbone`] and [`TextGenerator`]:
//!
//! * `encode` preprocesses the image as the reference does ([`preprocess`]),
//!   builds Embodied-R1's chat ([`chat`]), runs the vision tower
//!   ([`vision`]) and the language model ([`text`]) and returns `H_mm`, the
//!   hidden states of the whole templated sequence at the configured layer
//!   (Hugging Face's `hidden_states[k]`; the last, normed, by default), with
//!   `visual_range` the `<|image_pad|>` positions and `text_range` the
//!   prompt's tokens, and `F_vis`, the merger output reshaped to
//!   `[out_hidden, h / 2, w / 2]` on the merged patch grid;
//! * `generate` decodes greedily with a KV cache and Hugging Face's
//!   repetition penalty (1.05 as in Embodied-R1's evaluation by default).
//!
//! LoRA ([`crate::lora`]) applies to the language model's q, k, v and o
//! projections per expert.

pub mod chat;
pub mod config;
mod layers;
pub mod preprocess;
pub mod text;
pub mod vision;
pub mod weights;

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::VarBuilder;
use image::RgbImage;

use crate::backbone::{Backbone, BackboneOutput, Expert, Generation, TextGenerator};
use crate::error::{BackboneError, Result};
use crate::lora::{ExpertLora, LoraConfig};

pub use chat::{ChatTokenizer, ChatTokens};
pub use config::{Qwen25VlConfig, TextConfig, VisionConfig};
pub use preprocess::{PixelValues, PreprocessorConfig};
pub use weights::{
    CheckpointFiles, CheckpointKind, EMBODIED_R1_HF_ID, NORA15_HF_ID, NORA15_VLM_DIR, TensorLayout,
};

use crate::layers::KvCache;
use text::{TextModel, apply_repetition_penalty, argmax};
use vision::VisionTower;

/// Embodied-R1's repetition penalty (greedy decoding, REFERENCE.md).
pub const EMBODIED_R1_REPETITION_PENALTY: f32 = 1.05;

/// How to open and run the backbone.
#[derive(Debug, Clone)]
pub struct Qwen25VlOptions {
    /// The device the weights are loaded onto (converted to f32).
    pub device: Device,
    /// Which hidden states are `H_mm`: 0 = embeddings, k = after layer k,
    /// `num_hidden_layers` (the default, `None`) = the final normed states.
    pub hidden_layer: Option<usize>,
    /// Overrides `min_pixels` of the image processor (Embodied-R1 evaluates with 256 * 28 * 28).
    pub min_pixels: Option<u64>,
    /// Overrides `max_pixels` of the image processor (Embodied-R1 evaluates with 1605632).
    pub max_pixels: Option<u64>,
    /// The repetition penalty of `generate`.
    pub repetition_penalty: f32,
}

impl Default for Qwen25VlOptions {
    fn default() -> Self {
        Self {
            device: Device::Cpu,
            hidden_layer: None,
            min_pixels: None,
            max_pixels: None,
            repetition_penalty: EMBODIED_R1_REPETITION_PENALTY,
        }
    }
}

/// Everything the language model needs for one image and prompt.
#[derive(Debug, Clone)]
pub struct PreparedInput {
    /// The vision tower's input.
    pub pixel_values: PixelValues,
    /// The templated, tokenized conversation.
    pub tokens: ChatTokens,
    /// Multimodal position ids (temporal, height, width) per token.
    pub positions: [Vec<i64>; 3],
    /// Added to a token's index to get the position id of tokens after the prompt.
    pub rope_delta: i64,
}

/// The Qwen2.5-VL backbone.
#[derive(Debug, Clone)]
pub struct Qwen25Vl {
    cfg: Qwen25VlConfig,
    preprocessor: PreprocessorConfig,
    tokenizer: ChatTokenizer,
    vision: VisionTower,
    text: TextModel,
    loras: BTreeMap<Expert, ExpertLora>,
    hidden_layer: usize,
    repetition_penalty: f32,
    device: Device,
    notes: Vec<String>,
}

/// Opens the checkpoint in `dir`: every missing file is named, with where to get the weights.
pub fn open_qwen2_5_vl(dir: &Path, options: Qwen25VlOptions) -> Result<Qwen25Vl> {
    let files = CheckpointFiles::locate(dir)?;
    let cfg = Qwen25VlConfig::from_file(&files.config)?;
    let mut preprocessor = match &files.preprocessor {
        Some(p) => PreprocessorConfig::from_file(p)?,
        None => PreprocessorConfig::default(),
    };
    if let Some(m) = options.min_pixels {
        preprocessor.min_pixels = m;
    }
    if let Some(m) = options.max_pixels {
        preprocessor.max_pixels = m;
    }
    preprocessor.validate().map_err(|reason| {
        BackboneError::config(
            "min_pixels/max_pixels",
            format!("{}/{}", preprocessor.min_pixels, preprocessor.max_pixels),
            &reason,
        )
    })?;
    let tokenizer = ChatTokenizer::from_file(&files.tokenizer, &cfg)?;
    let layout = TensorLayout::detect(&files)?;
    let mut notes = Vec::new();
    if files.kind == CheckpointKind::Nora15 {
        let actions = tokenizer.action_tokens(&files.tokenizer, cfg.text.vocab_size)?;
        notes.push(format!(
            "NORA-1.5 checkpoint: the VLM under `vlm.`; FAST action tokens <robot_action_0..{}> at ids {}..{}",
            actions.len() - 1,
            actions.start,
            actions.end - 1
        ));
    }
    let unused = layout.unused(&files);
    if !unused.is_empty() {
        let list: Vec<String> = unused.iter().map(|(m, n)| format!("{m}.* ({n})")).collect();
        notes.push(format!(
            "not loaded (outside the VLM; the typed heads read its hidden states only): {}",
            list.join(", ")
        ));
    }
    let (vb, errors) = files.var_builder(DType::F32, &options.device)?;
    let mut model = Qwen25Vl::new(cfg, preprocessor, tokenizer, vb, layout, &options)
        .map_err(|e| errors.explain(e))?;
    model.notes = notes;
    Ok(model)
}

impl Qwen25Vl {
    /// Builds the model from `vb` with the tensor names of `layout`.
    pub fn new(
        cfg: Qwen25VlConfig,
        preprocessor: PreprocessorConfig,
        tokenizer: ChatTokenizer,
        vb: VarBuilder,
        layout: TensorLayout,
        options: &Qwen25VlOptions,
    ) -> Result<Self> {
        let v = &cfg.vision;
        if preprocessor.patch_size as usize != v.patch_size
            || preprocessor.merge_size as usize != v.spatial_merge_size
            || preprocessor.temporal_patch_size as usize != v.temporal_patch_size
        {
            return Err(BackboneError::config(
                "preprocessor_config.json patch_size/merge_size/temporal_patch_size",
                format!(
                    "{}/{}/{}",
                    preprocessor.patch_size,
                    preprocessor.merge_size,
                    preprocessor.temporal_patch_size
                ),
                &format!(
                    "must match the vision config {}/{}/{}",
                    v.patch_size, v.spatial_merge_size, v.temporal_patch_size
                ),
            ));
        }
        if v.out_hidden_size != cfg.text.hidden_size {
            return Err(BackboneError::config(
                "vision_config.out_hidden_size",
                v.out_hidden_size,
                &format!("must equal the language width {}", cfg.text.hidden_size),
            ));
        }
        let layers = cfg.text.num_hidden_layers;
        let hidden_layer = options.hidden_layer.unwrap_or(layers);
        if hidden_layer > layers {
            return Err(BackboneError::config(
                "hidden_layer",
                hidden_layer,
                &format!("must be in 0..={layers}"),
            ));
        }
        let vision = VisionTower::new(v, vb.pp(layout.vision))?;
        let text = TextModel::new(&cfg.text, vb.pp(layout.text), vb.pp(layout.lm_head))?;
        Ok(Self {
            device: vb.device().clone(),
            cfg,
            preprocessor,
            tokenizer,
            vision,
            text,
            loras: BTreeMap::new(),
            hidden_layer,
            repetition_penalty: options.repetition_penalty,
            notes: Vec::new(),
        })
    }

    /// What loading the checkpoint found worth saying: its kind, the
    /// tensors it holds that were not loaded.
    pub fn checkpoint_notes(&self) -> &[String] {
        &self.notes
    }

    /// The model configuration.
    pub fn config(&self) -> &Qwen25VlConfig {
        &self.cfg
    }

    /// The image processor settings in use.
    pub fn preprocessor(&self) -> &PreprocessorConfig {
        &self.preprocessor
    }

    /// The tokenizer and chat template.
    pub fn tokenizer(&self) -> &ChatTokenizer {
        &self.tokenizer
    }

    /// Which hidden states `encode` returns (see [`Qwen25VlOptions::hidden_layer`]).
    pub fn hidden_layer(&self) -> usize {
        self.hidden_layer
    }

    /// What changes `encode`'s hidden states besides the checkpoint's files
    /// (for [`crate::fingerprint::checkpoint_fingerprint`]).
    pub fn fingerprint_settings(&self) -> String {
        format!(
            "hidden_layer={} min_pixels={} max_pixels={}",
            self.hidden_layer, self.preprocessor.min_pixels, self.preprocessor.max_pixels
        )
    }

    /// Chooses which hidden states `encode` returns.
    pub fn set_hidden_layer(&mut self, layer: usize) -> Result<()> {
        let n = self.cfg.text.num_hidden_layers;
        if layer > n {
            return Err(BackboneError::config(
                "hidden_layer",
                layer,
                &format!("must be in 0..={n}"),
            ));
        }
        self.hidden_layer = layer;
        Ok(())
    }

    /// Creates (from `vb`, PEFT names `layers.{i}.self_attn.{q,k,v,o}_proj.lora_{A,B}.weight`)
    /// and attaches the LoRA state of `expert`.
    pub fn attach_lora(&mut self, expert: Expert, cfg: &LoraConfig, vb: VarBuilder) -> Result<()> {
        let lora = self.text.new_lora(cfg, vb)?;
        self.loras.insert(expert, lora);
        Ok(())
    }

    fn lora(&self, expert: Option<Expert>) -> Result<Option<&ExpertLora>> {
        match expert {
            None => Ok(None),
            Some(e) => self.loras.get(&e).map(Some).ok_or_else(|| {
                BackboneError::Unsupported(format!(
                    "the qwen2_5_vl backbone has no LoRA state for expert `{e}`"
                ))
            }),
        }
    }

    /// Preprocesses the image, templates and tokenizes the prompt, and computes the position ids.
    pub fn prepare(&self, image: &RgbImage, prompt: &str) -> Result<PreparedInput> {
        let pixel_values = preprocess::preprocess(image, &self.preprocessor)?;
        let [t, h, w] = pixel_values.grid_thw;
        let m = self.cfg.vision.spatial_merge_size;
        let (lh, lw) = (h / m, w / m);
        let tokens = self.tokenizer.encode_chat(prompt, t * lh * lw)?;
        // Text before the image counts up; the image's tokens take (start, start + row,
        // start + column); text after it continues from the largest id + 1.
        let n = tokens.ids.len();
        let start = tokens.image_range.start as i64;
        let mut positions = [vec![0i64; n], vec![0i64; n], vec![0i64; n]];
        for i in 0..tokens.image_range.start {
            for p in &mut positions {
                p[i] = i as i64;
            }
        }
        let mut next = start;
        for (k, i) in tokens.image_range.clone().enumerate() {
            let (frame, row, col) = (k / (lh * lw), (k / lw) % lh, k % lw);
            positions[0][i] = start + frame as i64;
            positions[1][i] = start + row as i64;
            positions[2][i] = start + col as i64;
            next = next.max(positions[0][i].max(positions[1][i]).max(positions[2][i]) + 1);
        }
        for i in tokens.image_range.end..n {
            let p = next + (i - tokens.image_range.end) as i64;
            for pos in &mut positions {
                pos[i] = p;
            }
        }
        let max = positions.iter().flatten().copied().max().unwrap_or(-1);
        Ok(PreparedInput {
            pixel_values,
            rope_delta: max + 1 - n as i64,
            positions,
            tokens,
        })
    }

    /// The vision tower's output [merged tokens, out_hidden] for preprocessed pixels.
    pub fn vision_features(&self, pixel_values: &PixelValues) -> Result<Tensor> {
        let pv = Tensor::from_slice(
            &pixel_values.values,
            (pixel_values.patches(), pixel_values.patch_dim),
            &self.device,
        )?;
        self.vision.forward(&pv, pixel_values.grid_thw)
    }

    /// The multimodal input embeddings [1, L, D]: token embeddings with the
    /// `<|image_pad|>` rows replaced by the vision features.
    fn input_embeddings(&self, input: &PreparedInput, features: &Tensor) -> Result<Tensor> {
        let emb = self.text.embed(&input.tokens.ids, &self.device)?;
        let r = &input.tokens.image_range;
        let n = input.tokens.ids.len();
        let mut parts = Vec::with_capacity(3);
        if r.start > 0 {
            parts.push(emb.narrow(1, 0, r.start)?);
        }
        parts.push(features.unsqueeze(0)?);
        if r.end < n {
            parts.push(emb.narrow(1, r.end, n - r.end)?);
        }
        Ok(Tensor::cat(&parts, 1)?)
    }

    /// Hidden states [L, D] at `layer` (Hugging Face's `hidden_states[layer]`), the
    /// final normed states [L, D] and the vision features, with the LoRA of `expert`.
    pub fn forward(
        &self,
        input: &PreparedInput,
        layer: usize,
        expert: Option<Expert>,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        if layer > self.cfg.text.num_hidden_layers {
            return Err(BackboneError::config(
                "hidden_layer",
                layer,
                &format!("must be in 0..={}", self.cfg.text.num_hidden_layers),
            ));
        }
        let features = self.vision_features(&input.pixel_values)?;
        let x = self.input_embeddings(input, &features)?;
        let out = self
            .text
            .forward(&x, &input.positions, layer, self.lora(expert)?, None)?;
        Ok((out.selected.squeeze(0)?, out.last.squeeze(0)?, features))
    }

    /// LM logits [L, V] of the whole templated sequence (base weights).
    pub fn logits(&self, input: &PreparedInput) -> Result<Tensor> {
        let (_, last, _) = self.forward(input, self.hidden_layer, None)?;
        self.text.logits(&last)
    }

    /// Greedy decoding of at most `max_new_tokens` after the templated prompt with a
    /// KV cache; stops after `<|im_end|>` or `<|endoftext|>`. Returns the new ids.
    pub fn generate_ids(
        &self,
        image: &RgbImage,
        prompt: &str,
        max_new_tokens: usize,
        repetition_penalty: f32,
    ) -> Result<Vec<u32>> {
        let mut decoder = self.start_decoding(image, prompt, repetition_penalty)?;
        let mut generated = Vec::new();
        for _ in 0..max_new_tokens {
            let next = decoder.pick()?;
            generated.push(next);
            if self.tokenizer.stop_tokens().contains(&next) || generated.len() == max_new_tokens {
                break;
            }
            decoder.advance(next)?;
        }
        Ok(generated)
    }

    /// Runs the templated prompt through the model once (the prefill) and
    /// returns the greedy decoder positioned after it.
    pub fn start_decoding(
        &self,
        image: &RgbImage,
        prompt: &str,
        repetition_penalty: f32,
    ) -> Result<GreedyDecoder<'_>> {
        if !(repetition_penalty.is_finite() && repetition_penalty > 0.0) {
            return Err(BackboneError::config(
                "repetition_penalty",
                repetition_penalty,
                "must be a positive number",
            ));
        }
        let input = self.prepare(image, prompt)?;
        let features = self.vision_features(&input.pixel_values)?;
        let x = self.input_embeddings(&input, &features)?;
        let mut caches: Vec<KvCache> = self.text.new_cache();
        let out = self.text.forward(
            &x,
            &input.positions,
            self.cfg.text.num_hidden_layers,
            None,
            Some(&mut caches),
        )?;
        let n = input.tokens.ids.len();
        let logits = self.text.logits(&out.last.i((0, n - 1..n))?)?.squeeze(0)?;
        Ok(GreedyDecoder {
            model: self,
            caches,
            seen: input.tokens.ids,
            logits,
            rope_delta: input.rope_delta,
            repetition_penalty,
        })
    }

    fn visual_grid(&self, input: &PreparedInput) -> (usize, usize) {
        let [_, h, w] = input.pixel_values.grid_thw;
        let m = self.cfg.vision.spatial_merge_size;
        (h / m, w / m)
    }
}

/// Greedy decoding with a KV cache (base weights, Hugging Face's repetition
/// penalty): [`GreedyDecoder::pick`] chooses the next token from the
/// current logits, [`GreedyDecoder::advance`] runs it through the model.
/// Cloning it forks the cache.
#[derive(Clone)]
pub struct GreedyDecoder<'a> {
    model: &'a Qwen25Vl,
    caches: Vec<KvCache>,
    seen: Vec<u32>,
    logits: Tensor,
    rope_delta: i64,
    repetition_penalty: f32,
}

impl GreedyDecoder<'_> {
    /// The greedy choice after the sequence so far.
    pub fn pick(&self) -> Result<u32> {
        let mut l = self.logits.to_vec1::<f32>()?;
        apply_repetition_penalty(&mut l, &self.seen, self.repetition_penalty);
        Ok(argmax(&l) as u32)
    }

    /// Appends `token` to the sequence: one step of the language model over
    /// the cache, which leaves the logits of the token after it.
    pub fn advance(&mut self, token: u32) -> Result<()> {
        let m = self.model;
        self.seen.push(token);
        let pos = (self.seen.len() - 1) as i64 + self.rope_delta;
        let x = m.text.embed(&[token], &m.device)?;
        let out = m.text.forward(
            &x,
            &[vec![pos], vec![pos], vec![pos]],
            m.cfg.text.num_hidden_layers,
            None,
            Some(&mut self.caches),
        )?;
        self.logits = m.text.logits(&out.last.i((0, 0..1))?)?.squeeze(0)?;
        Ok(())
    }

    /// How many positions the cache holds (prompt and tokens advanced).
    pub fn cached(&self) -> usize {
        self.caches.first().map_or(0, KvCache::len)
    }
}

impl Backbone for Qwen25Vl {
    fn name(&self) -> &str {
        "qwen2_5_vl"
    }

    fn hidden_size(&self) -> usize {
        self.cfg.text.hidden_size
    }

    fn visual_channels(&self) -> usize {
        self.cfg.vision.out_hidden_size
    }

    fn image_size(&self) -> Option<(u32, u32)> {
        None
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn encode(
        &self,
        image: &RgbImage,
        prompt: &str,
        expert: Option<Expert>,
    ) -> Result<BackboneOutput> {
        let input = self.prepare(image, prompt)?;
        let (hidden, _, features) = self.forward(&input, self.hidden_layer, expert)?;
        let (gh, gw) = self.visual_grid(&input);
        let c = self.cfg.vision.out_hidden_size;
        // Merged tokens are row-major over the merged grid: [gh * gw, C] -> [C, gh, gw].
        let visual_features = features.t()?.reshape((c, gh, gw))?.contiguous()?;
        let out = BackboneOutput {
            hidden,
            visual_features,
            visual_range: input.tokens.image_range.clone(),
            text_range: input.tokens.prompt_range.clone(),
        };
        out.validate()?;
        Ok(out)
    }
}

impl TextGenerator for Qwen25Vl {
    fn generate(
        &self,
        image: &RgbImage,
        prompt: &str,
        max_new_tokens: usize,
    ) -> Result<Generation> {
        let ids = self.generate_ids(image, prompt, max_new_tokens, self.repetition_penalty)?;
        Ok(Generation {
            text: self.tokenizer.decode(&ids)?,
            generated_tokens: ids.len(),
        })
    }
}
