//! The embedded vision-language backbone: small enough to train on a CPU.
//!
//! A patch-embedding vision tower (stride-`patch_size` convolution, learned
//! row and column embeddings, transformer blocks) produces `F_vis` on the
//! patch grid; its tokens are projected to the language width and followed by
//! the prompt tokens; a causal multimodal transformer runs over
//! `[visual tokens; text tokens]`; an LM head decodes text for the baseline.
//!
//! ```
//! use candle_core::Device;
//! use pvla_backbone::Backbone;
//! use pvla_backbone::embedded::{EmbeddedBackbone, EmbeddedConfig};
//! use pvla_backbone::tokenizer::Tokenizer;
//!
//! let cfg = EmbeddedConfig::tiny();
//! let tok = Tokenizer::build(["put carrot on plate"], 1, 64);
//! let model = EmbeddedBackbone::fresh(cfg.clone(), tok, &[], 0, &Device::Cpu).unwrap();
//! let image = image::RgbImage::new(cfg.image_width, cfg.image_height);
//! let out = model.encode(&image, "put carrot on plate", None).unwrap();
//! // [N, D] with N = visual tokens + prompt tokens.
//! assert_eq!(out.hidden.dims(), &[cfg.grid().0 * cfg.grid().1 + 4, cfg.hidden]);
//! ```

use std::collections::BTreeMap;

use candle_core::{D, Device, IndexOp, Module, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, Embedding, Linear, VarBuilder, VarMap};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::backbone::{
    Backbone, BackboneOutput, BatchedOutput, Expert, Generation, TextGenerator, check_image_size,
    image_tensor,
};
use crate::error::{BackboneError, Result};
use crate::init::SeededVarMap;
use crate::layers::{Block, KvCache, LayerNorm, causal_mask};
use crate::lora::{ExpertLora, LoraConfig};
use crate::tokenizer::{BOS, EOS, Tokenizer};

/// Sizes of the embedded backbone (saved as `backbone.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmbeddedConfig {
    /// Input image width in pixels.
    pub image_width: u32,
    /// Input image height in pixels.
    pub image_height: u32,
    /// Square patch side; width and height must be multiples of it.
    pub patch_size: usize,
    /// C, the vision tower width (channels of `F_vis`).
    pub vision_hidden: usize,
    /// Vision transformer blocks.
    pub vision_layers: usize,
    /// Vision attention heads.
    pub vision_heads: usize,
    /// D, the multimodal transformer width.
    pub hidden: usize,
    /// Multimodal transformer blocks.
    pub layers: usize,
    /// Multimodal attention heads.
    pub heads: usize,
    /// FFN width of every block.
    pub ffn: usize,
    /// Longest multimodal sequence (visual + prompt + generated tokens).
    pub max_positions: usize,
    /// Which layer's output is `H_mm` (1..=layers; `layers` = after the final norm).
    pub hidden_layer: usize,
    /// Rank and scale of the per-expert LoRA.
    #[serde(default)]
    pub lora: LoraConfig,
}

impl Default for EmbeddedConfig {
    fn default() -> Self {
        Self {
            image_width: 128,
            image_height: 96,
            patch_size: 16,
            vision_hidden: 64,
            vision_layers: 2,
            vision_heads: 4,
            hidden: 128,
            layers: 4,
            heads: 4,
            ffn: 256,
            max_positions: 320,
            hidden_layer: 4,
            lora: LoraConfig::default(),
        }
    }
}

impl EmbeddedConfig {
    /// A very small configuration for tests and doc examples.
    pub fn tiny() -> Self {
        Self {
            image_width: 32,
            image_height: 24,
            patch_size: 8,
            vision_hidden: 16,
            vision_layers: 1,
            vision_heads: 2,
            hidden: 32,
            layers: 2,
            heads: 2,
            ffn: 64,
            max_positions: 96,
            hidden_layer: 2,
            lora: LoraConfig {
                rank: 2,
                alpha: 4.0,
            },
        }
    }

    /// The patch grid (h, w).
    pub fn grid(&self) -> (usize, usize) {
        (
            self.image_height as usize / self.patch_size,
            self.image_width as usize / self.patch_size,
        )
    }

    /// Rejects sizes the model cannot be built with.
    pub fn validate(&self) -> Result<()> {
        if self.patch_size == 0
            || !(self.image_width as usize).is_multiple_of(self.patch_size)
            || !(self.image_height as usize).is_multiple_of(self.patch_size)
        {
            return Err(BackboneError::config(
                "backbone.patch_size",
                self.patch_size,
                &format!(
                    "must divide the image size {}x{}",
                    self.image_width, self.image_height
                ),
            ));
        }
        for (field, dim, heads) in [
            (
                "backbone.vision_hidden",
                self.vision_hidden,
                self.vision_heads,
            ),
            ("backbone.hidden", self.hidden, self.heads),
        ] {
            if heads == 0 || !dim.is_multiple_of(heads) {
                return Err(BackboneError::config(
                    field,
                    dim,
                    &format!("must be divisible by the {heads} heads"),
                ));
            }
        }
        if self.hidden_layer == 0 || self.hidden_layer > self.layers {
            return Err(BackboneError::config(
                "backbone.hidden_layer",
                self.hidden_layer,
                &format!("must be in 1..={}", self.layers),
            ));
        }
        let (gh, gw) = self.grid();
        if self.max_positions <= gh * gw {
            return Err(BackboneError::config(
                "backbone.max_positions",
                self.max_positions,
                &format!("must exceed the {} visual tokens", gh * gw),
            ));
        }
        self.lora.validate()
    }
}

/// Patch embedding + 2-D position embedding + transformer blocks.
#[derive(Debug, Clone)]
struct VisionTower {
    patch_embed: Conv2d,
    row_embed: Embedding,
    col_embed: Embedding,
    blocks: Vec<Block>,
    norm: LayerNorm,
    grid: (usize, usize),
}

impl VisionTower {
    fn new(cfg: &EmbeddedConfig, vb: VarBuilder) -> Result<Self> {
        let conv = Conv2dConfig {
            stride: cfg.patch_size,
            ..Default::default()
        };
        let grid = cfg.grid();
        Ok(Self {
            patch_embed: candle_nn::conv2d(
                3,
                cfg.vision_hidden,
                cfg.patch_size,
                conv,
                vb.pp("patch_embed"),
            )?,
            row_embed: candle_nn::embedding(grid.0, cfg.vision_hidden, vb.pp("row_embed"))?,
            col_embed: candle_nn::embedding(grid.1, cfg.vision_hidden, vb.pp("col_embed"))?,
            blocks: (0..cfg.vision_layers)
                .map(|i| {
                    Block::new(
                        cfg.vision_hidden,
                        cfg.vision_heads,
                        cfg.ffn,
                        vb.pp("blocks").pp(i),
                    )
                })
                .collect::<Result<_>>()?,
            norm: LayerNorm::new(cfg.vision_hidden, vb.pp("norm"))?,
            grid,
        })
    }

    /// images [B, 3, H, W] -> (tokens [B, h*w, C], F_vis [B, C, h, w]).
    fn forward(&self, images: &Tensor) -> Result<(Tensor, Tensor)> {
        let (gh, gw) = self.grid;
        let x = self.patch_embed.forward(images)?; // [B, C, h, w]
        let (b, c, _, _) = x.dims4()?;
        let x = x.flatten_from(2)?.transpose(1, 2)?; // [B, h*w, C]
        let dev = images.device();
        let rows = self
            .row_embed
            .forward(&Tensor::arange(0u32, gh as u32, dev)?)?; // [h, C]
        let cols = self
            .col_embed
            .forward(&Tensor::arange(0u32, gw as u32, dev)?)?; // [w, C]
        let pos = rows
            .unsqueeze(1)?
            .broadcast_add(&cols.unsqueeze(0)?)?
            .reshape((gh * gw, c))?;
        let mut x = x.broadcast_add(&pos)?;
        for block in &self.blocks {
            x = block.forward(&x, None, None, None)?;
        }
        let x = self.norm.forward(&x)?;
        let fvis = x.transpose(1, 2)?.reshape((b, c, gh, gw))?;
        Ok((x, fvis))
    }
}

/// The embedded backbone: vision tower, multimodal transformer, LM head, per-expert LoRA.
#[derive(Debug, Clone)]
pub struct EmbeddedBackbone {
    cfg: EmbeddedConfig,
    tokenizer: Tokenizer,
    vision: VisionTower,
    vis_proj: Linear,
    embed_tokens: Embedding,
    embed_positions: Embedding,
    layers: Vec<Block>,
    norm: LayerNorm,
    lm_head: Linear,
    loras: BTreeMap<Expert, ExpertLora>,
    /// The text baseline's own LoRA state: language-model answers decode
    /// through it, so later stages that retrain the base weights for the
    /// typed heads can leave the baseline a state of its own to relearn.
    text_lora: Option<ExpertLora>,
    device: Device,
}

/// Decoding options of the text baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeOptions {
    /// Longest answer in tokens.
    pub max_new_tokens: usize,
    /// Embodied-R1 decodes greedily with a repetition penalty of 1.05; with
    /// digit-level tokens a coordinate repeats digits by design, so 1.0 is the default here.
    pub repetition_penalty: f32,
    /// EOS is suppressed until this many tokens are out (as in Hugging Face's
    /// `min_new_tokens`); benchmarks use it to decode a full-length answer.
    pub min_new_tokens: usize,
}

impl Default for DecodeOptions {
    fn default() -> Self {
        Self {
            max_new_tokens: 96,
            repetition_penalty: 1.0,
            min_new_tokens: 0,
        }
    }
}

impl EmbeddedBackbone {
    /// Builds the model from `vb` (base weights), one `VarBuilder` per expert
    /// LoRA and, when the text baseline has a LoRA state of its own, its `VarBuilder`.
    pub fn new(
        cfg: EmbeddedConfig,
        tokenizer: Tokenizer,
        vb: VarBuilder,
        lora_vbs: &[(Expert, VarBuilder)],
        text_lora_vb: Option<VarBuilder>,
    ) -> Result<Self> {
        cfg.validate()?;
        let v = tokenizer.vocab_size();
        let layers = (0..cfg.layers)
            .map(|i| Block::new(cfg.hidden, cfg.heads, cfg.ffn, vb.pp("layers").pp(i)))
            .collect::<Result<_>>()?;
        let mut loras = BTreeMap::new();
        for (e, lvb) in lora_vbs {
            loras.insert(
                *e,
                ExpertLora::new(&cfg.lora, cfg.layers, cfg.hidden, lvb.clone())?,
            );
        }
        let text_lora = text_lora_vb
            .map(|tvb| ExpertLora::new(&cfg.lora, cfg.layers, cfg.hidden, tvb))
            .transpose()?;
        Ok(Self {
            vision: VisionTower::new(&cfg, vb.pp("vision"))?,
            vis_proj: candle_nn::linear(cfg.vision_hidden, cfg.hidden, vb.pp("vis_proj"))?,
            embed_tokens: candle_nn::embedding(v, cfg.hidden, vb.pp("embed_tokens"))?,
            embed_positions: candle_nn::embedding(
                cfg.max_positions,
                cfg.hidden,
                vb.pp("embed_positions"),
            )?,
            layers,
            norm: LayerNorm::new(cfg.hidden, vb.pp("norm"))?,
            lm_head: candle_nn::linear_no_bias(cfg.hidden, v, vb.pp("lm_head"))?,
            loras,
            text_lora,
            device: vb.device().clone(),
            cfg,
            tokenizer,
        })
    }

    /// A freshly initialised model (seeded), with LoRA for `experts`; its variables are not kept.
    pub fn fresh(
        cfg: EmbeddedConfig,
        tokenizer: Tokenizer,
        experts: &[Expert],
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let vb = SeededVarMap::new(VarMap::new(), seed).var_builder(device);
        let lvbs: Vec<_> = experts
            .iter()
            .map(|e| {
                (
                    *e,
                    SeededVarMap::new(VarMap::new(), seed).var_builder(device),
                )
            })
            .collect();
        Self::new(cfg, tokenizer, vb, &lvbs, None)
    }

    /// The configuration.
    pub fn config(&self) -> &EmbeddedConfig {
        &self.cfg
    }

    /// The tokenizer saved with the model.
    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    /// Number of visual tokens.
    pub fn visual_tokens(&self) -> usize {
        let (h, w) = self.cfg.grid();
        h * w
    }

    fn lora(&self, expert: Option<Expert>) -> Result<Option<&ExpertLora>> {
        match expert {
            None => Ok(None),
            Some(e) => self.loras.get(&e).map(Some).ok_or_else(|| {
                BackboneError::Unsupported(format!(
                    "the backbone has no LoRA state for expert `{e}`"
                ))
            }),
        }
    }

    /// Embeds images and token ids into the multimodal sequence [B, n_vis + L, D] and F_vis.
    fn embed(&self, images: &Tensor, ids: &Tensor, offset: usize) -> Result<(Tensor, Tensor)> {
        let (vis_tokens, fvis) = self.vision.forward(images)?;
        let vis = self.vis_proj.forward(&vis_tokens)?;
        let txt = self.embed_tokens.forward(ids)?;
        let x = Tensor::cat(&[vis, txt], 1)?;
        let n = x.dim(1)?;
        self.check_positions(offset + n)?;
        let pos = self.embed_positions.forward(&Tensor::arange(
            offset as u32,
            (offset + n) as u32,
            &self.device,
        )?)?;
        Ok((x.broadcast_add(&pos)?, fvis))
    }

    fn check_positions(&self, n: usize) -> Result<()> {
        if n > self.cfg.max_positions {
            return Err(BackboneError::Shape {
                what: "multimodal sequence".into(),
                got: vec![n],
                expected: format!("at most max_positions = {} tokens", self.cfg.max_positions),
            });
        }
        Ok(())
    }

    /// Runs the transformer; returns (`H_mm` from `hidden_layer`, final normed states).
    fn run_layers(
        &self,
        x: Tensor,
        lora: Option<&ExpertLora>,
        mut caches: Option<&mut Vec<KvCache>>,
    ) -> Result<(Tensor, Tensor)> {
        let l = x.dim(1)?;
        let offset = caches
            .as_ref()
            .and_then(|c| c.first())
            .map_or(0, KvCache::len);
        let mask = if l > 1 {
            Some(causal_mask(l, offset, &self.device)?)
        } else {
            None
        };
        let mut x = x;
        let mut h_mm = None;
        for (i, layer) in self.layers.iter().enumerate() {
            let cache = caches.as_mut().map(|c| &mut c[i]);
            x = layer.forward(&x, mask.as_ref(), lora.map(|lo| &lo.layers[i]), cache)?;
            if i + 1 == self.cfg.hidden_layer && i + 1 < self.cfg.layers {
                h_mm = Some(x.clone());
            }
        }
        let normed = self.norm.forward(&x)?;
        Ok((h_mm.unwrap_or_else(|| normed.clone()), normed))
    }

    /// Batched encoding for training: images [B, 3, H, W], ids [B, L] (right-padded).
    /// Returns `H_mm` [B, n_vis + L, D] and F_vis [B, C, h, w]. Causal attention keeps
    /// the right padding invisible to real tokens.
    pub fn forward_batch(
        &self,
        images: &Tensor,
        ids: &Tensor,
        expert: Option<Expert>,
    ) -> Result<(Tensor, Tensor)> {
        let (x, fvis) = self.embed(images, ids, 0)?;
        let (h, _) = self.run_layers(x, self.lora(expert)?, None)?;
        Ok((h, fvis))
    }

    /// Whether the text baseline decodes through a LoRA state of its own.
    pub fn has_text_lora(&self) -> bool {
        self.text_lora.is_some()
    }

    /// LM logits [B, n_vis + L, V] of a batch (base weights and the text
    /// baseline's LoRA when there is one), for the text baseline's training.
    pub fn lm_logits(&self, images: &Tensor, ids: &Tensor) -> Result<Tensor> {
        let (x, _) = self.embed(images, ids, 0)?;
        let (_, normed) = self.run_layers(x, self.text_lora.as_ref(), None)?;
        Ok(self.lm_head.forward(&normed)?)
    }

    /// Greedy decoding with a KV cache: the prompt and BOS are processed once,
    /// then one token per step attends to the cached keys and values.
    pub fn generate_with(
        &self,
        image: &RgbImage,
        prompt: &str,
        opts: DecodeOptions,
    ) -> Result<Generation> {
        self.check_image(image)?;
        let img = image_tensor(image, &self.device)?.unsqueeze(0)?;
        let mut ids = self.tokenizer.encode(prompt);
        ids.push(BOS);
        let ids_t = Tensor::new(ids.as_slice(), &self.device)?.unsqueeze(0)?;
        let (x, _) = self.embed(&img, &ids_t, 0)?;
        let prefix = x.dim(1)?;
        let mut caches = vec![KvCache::default(); self.layers.len()];
        let (_, normed) = self.run_layers(x, self.text_lora.as_ref(), Some(&mut caches))?;
        let mut logits = self
            .lm_head
            .forward(&normed.i((0, prefix - 1))?.unsqueeze(0)?)?
            .squeeze(0)?;
        let mut out: Vec<u32> = Vec::new();
        for _ in 0..opts.max_new_tokens {
            let mut l = logits.to_vec1::<f32>()?;
            if opts.repetition_penalty != 1.0 {
                for &t in &out {
                    let v = &mut l[t as usize];
                    *v = if *v > 0.0 {
                        *v / opts.repetition_penalty
                    } else {
                        *v * opts.repetition_penalty
                    };
                }
            }
            if out.len() < opts.min_new_tokens {
                l[EOS as usize] = f32::NEG_INFINITY;
            }
            let next = l
                .iter()
                .enumerate()
                .fold((0usize, f32::NEG_INFINITY), |acc, (i, &v)| {
                    if v > acc.1 { (i, v) } else { acc }
                })
                .0 as u32;
            out.push(next);
            if next == EOS {
                break;
            }
            // The token just chosen sits at this position of the sequence.
            let pos = prefix + out.len() - 1;
            self.check_positions(pos + 1)?;
            let emb = self
                .embed_tokens
                .forward(&Tensor::new(&[[next]], &self.device)?)?;
            let p = self
                .embed_positions
                .forward(&Tensor::new(&[pos as u32], &self.device)?)?;
            let x = emb.broadcast_add(&p)?;
            let (_, normed) = self.run_layers(x, self.text_lora.as_ref(), Some(&mut caches))?;
            logits = self
                .lm_head
                .forward(&normed.i((0, 0))?.unsqueeze(0)?)?
                .squeeze(0)?;
        }
        Ok(Generation {
            text: self.tokenizer.decode(&out),
            generated_tokens: out.len(),
        })
    }

    /// Greedy decoding without a cache (recomputes the whole sequence each step);
    /// the reference the cached decoder is tested against.
    pub fn generate_uncached(
        &self,
        image: &RgbImage,
        prompt: &str,
        max_new_tokens: usize,
    ) -> Result<Generation> {
        self.check_image(image)?;
        let img = image_tensor(image, &self.device)?.unsqueeze(0)?;
        let mut ids = self.tokenizer.encode(prompt);
        ids.push(BOS);
        let mut out = Vec::new();
        for _ in 0..max_new_tokens {
            let t = Tensor::new(ids.as_slice(), &self.device)?.unsqueeze(0)?;
            let logits = self.lm_logits(&img, &t)?;
            let n = logits.dim(1)?;
            let next = logits
                .i((0, n - 1))?
                .argmax(D::Minus1)?
                .to_scalar::<u32>()?;
            out.push(next);
            ids.push(next);
            if next == EOS {
                break;
            }
        }
        Ok(Generation {
            text: self.tokenizer.decode(&out),
            generated_tokens: out.len(),
        })
    }

    fn check_image(&self, image: &RgbImage) -> Result<()> {
        check_image_size(
            "embedded",
            image,
            (self.cfg.image_width, self.cfg.image_height),
        )
    }

    /// Stacks images into [B, 3, H, W], checking each size.
    pub fn image_batch(&self, images: &[&RgbImage]) -> Result<Tensor> {
        let ts = images
            .iter()
            .map(|im| {
                self.check_image(im)?;
                image_tensor(im, &self.device)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Tensor::stack(&ts, 0)?)
    }

    /// Right-padded token ids [B, L] and each prompt's length.
    pub fn token_batch(&self, prompts: &[&str]) -> Result<(Tensor, Vec<usize>)> {
        let enc: Vec<Vec<u32>> = prompts.iter().map(|p| self.tokenizer.encode(p)).collect();
        let l = enc.iter().map(Vec::len).max().unwrap_or(0).max(1);
        let lens = enc.iter().map(Vec::len).collect();
        let flat: Vec<u32> = enc
            .into_iter()
            .flat_map(|mut e| {
                e.resize(l, crate::tokenizer::PAD);
                e
            })
            .collect();
        Ok((
            Tensor::from_vec(flat, (prompts.len(), l), &self.device)?,
            lens,
        ))
    }
}

impl Backbone for EmbeddedBackbone {
    fn name(&self) -> &str {
        "embedded"
    }

    fn hidden_size(&self) -> usize {
        self.cfg.hidden
    }

    fn visual_channels(&self) -> usize {
        self.cfg.vision_hidden
    }

    fn image_size(&self) -> Option<(u32, u32)> {
        Some((self.cfg.image_width, self.cfg.image_height))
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
        let images = self.image_batch(&[image])?;
        let ids = self.tokenizer.encode(prompt);
        let ids_t = Tensor::from_vec(ids.clone(), (1, ids.len()), &self.device)?;
        let (h, fvis) = self.forward_batch(&images, &ids_t, expert)?;
        let n_vis = self.visual_tokens();
        let out = BackboneOutput {
            hidden: h.squeeze(0)?,
            visual_features: fvis.squeeze(0)?,
            visual_range: 0..n_vis,
            text_range: n_vis..n_vis + ids.len(),
        };
        out.validate()?;
        Ok(out)
    }

    fn encode_batch(
        &self,
        images: &[&RgbImage],
        prompts: &[&str],
        expert: Option<Expert>,
    ) -> Result<BatchedOutput> {
        let imgs = self.image_batch(images)?;
        let (ids, lens) = self.token_batch(prompts)?;
        let (h, fvis) = self.forward_batch(&imgs, &ids, expert)?;
        let n_vis = self.visual_tokens();
        let l = ids.dim(1)?;
        let mask: Vec<f32> = lens
            .iter()
            .flat_map(|&n| (0..n_vis + l).map(move |j| if j < n_vis + n { 1.0 } else { 0.0 }))
            .collect();
        crate::backbone::ensure_finite("H_mm", &h)?;
        Ok(BatchedOutput {
            hidden: h,
            key_mask: Tensor::from_vec(mask, (images.len(), n_vis + l), &self.device)?,
            visual_features: fvis,
            visual_range: 0..n_vis,
            pixels: Some(imgs),
        })
    }
}

impl TextGenerator for EmbeddedBackbone {
    fn generate(
        &self,
        image: &RgbImage,
        prompt: &str,
        max_new_tokens: usize,
    ) -> Result<Generation> {
        self.generate_with(
            image,
            prompt,
            DecodeOptions {
                max_new_tokens,
                ..DecodeOptions::default()
            },
        )
    }
}

/// Parameter count of a `VarMap`.
pub fn parameter_count(map: &VarMap) -> usize {
    map.all_vars().iter().map(|v| v.elem_count()).sum()
}
