//! Qwen2.5-VL's language model: Qwen2 decoder layers with grouped-query
//! attention and multimodal rotary embedding (mrope), RMSNorm, SwiGLU MLP,
//! and an LM head that is the embedding matrix when the config ties them.
//!
//! Multimodal RoPE gives every token three position ids (temporal, height,
//! width); the rotary frequencies are split into `mrope_section` chunks and
//! chunk i rotates by position id `i % 3`. Text tokens carry the same id in
//! all three, image tokens their grid row and column.

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Embedding, Linear, VarBuilder};

use super::config::TextConfig;
use super::layers::{RmsNorm, SwiGlu, apply_rotary, attention, cos_sin};
use crate::error::{BackboneError, Result};
use crate::layers::KvCache;
use crate::lora::{ExpertLora, LayerLora, LoraConfig, LoraWeights};

/// The rotary angles of a batch of positions: [L, head_dim / 2] per sequence.
#[derive(Debug, Clone)]
pub struct MultimodalRope {
    inv_freq: Vec<f32>,
    section: Vec<usize>,
}

impl MultimodalRope {
    /// Frequencies `theta^(-2j / head_dim)` and the mrope split.
    pub fn new(cfg: &TextConfig) -> Self {
        let hd = cfg.head_dim();
        Self {
            inv_freq: (0..hd / 2)
                .map(|j| (1.0 / cfg.rope_theta.powf((2 * j) as f64 / hd as f64)) as f32)
                .collect(),
            section: cfg.mrope_section.clone(),
        }
    }

    /// cos and sin [L, head_dim] for positions [3][L] (temporal, height, width).
    pub fn cos_sin(&self, positions: &[Vec<i64>; 3], device: &Device) -> Result<(Tensor, Tensor)> {
        let l = positions[0].len();
        let mut angles = Vec::with_capacity(l * self.inv_freq.len());
        let [t, h, w] = positions;
        for ((&pt, &ph), &pw) in t.iter().zip(h).zip(w) {
            let ids = [pt, ph, pw];
            let mut j = 0;
            for (chunk, &len) in self.section.iter().enumerate() {
                let p = ids[chunk % 3] as f32;
                angles.extend(self.inv_freq[j..j + len].iter().map(|f| p * f));
                j += len;
            }
        }
        cos_sin(&angles, l, device)
    }
}

/// Grouped-query self-attention: q, k, v with bias, o without.
#[derive(Debug, Clone)]
struct Attention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
}

impl Attention {
    fn new(cfg: &TextConfig, vb: VarBuilder) -> Result<Self> {
        let (d, hd) = (cfg.hidden_size, cfg.head_dim());
        let (h, kvh) = (cfg.num_attention_heads, cfg.num_key_value_heads);
        Ok(Self {
            q_proj: candle_nn::linear(d, h * hd, vb.pp("q_proj"))?,
            k_proj: candle_nn::linear(d, kvh * hd, vb.pp("k_proj"))?,
            v_proj: candle_nn::linear(d, kvh * hd, vb.pp("v_proj"))?,
            o_proj: candle_nn::linear_no_bias(h * hd, d, vb.pp("o_proj"))?,
            heads: h,
            kv_heads: kvh,
            head_dim: hd,
        })
    }

    fn project(base: &Linear, lora: Option<&LoraWeights>, x: &Tensor) -> Result<Tensor> {
        match lora {
            Some(l) => l.apply(base, x),
            None => Ok(base.forward(x)?),
        }
    }

    /// x [1, L, D] -> [1, L, D]; keys and values are appended to `cache` when given.
    fn forward(
        &self,
        x: &Tensor,
        rope: (&Tensor, &Tensor),
        mask: Option<&Tensor>,
        lora: Option<&LayerLora>,
        cache: Option<&mut KvCache>,
    ) -> Result<Tensor> {
        let (b, l, _) = x.dims3()?;
        let heads = |t: Tensor, n: usize| -> Result<Tensor> {
            Ok(t.reshape((b, l, n, self.head_dim))?
                .transpose(1, 2)?
                .contiguous()?)
        };
        let q = heads(
            Self::project(&self.q_proj, lora.map(|l| &l.q_proj), x)?,
            self.heads,
        )?;
        let k = heads(
            Self::project(&self.k_proj, lora.map(|l| &l.k_proj), x)?,
            self.kv_heads,
        )?;
        let v = heads(
            Self::project(&self.v_proj, lora.map(|l| &l.v_proj), x)?,
            self.kv_heads,
        )?;
        let (cos, sin) = rope;
        let q = apply_rotary(&q, cos, sin)?;
        let k = apply_rotary(&k, cos, sin)?;
        let (k, v) = match cache {
            Some(c) => c.append(k, v)?,
            None => (k, v),
        };
        // Each key/value head serves heads / kv_heads query heads.
        let rep = self.heads / self.kv_heads;
        let repeat = |t: Tensor| -> Result<Tensor> {
            if rep == 1 {
                return Ok(t);
            }
            let (b, kvh, s, hd) = t.dims4()?;
            Ok(t.unsqueeze(2)?
                .expand((b, kvh, rep, s, hd))?
                .reshape((b, kvh * rep, s, hd))?)
        };
        let o = attention(&q, &repeat(k)?, &repeat(v)?, mask)?;
        let o = o
            .transpose(1, 2)?
            .reshape((b, l, self.heads * self.head_dim))?;
        Self::project(&self.o_proj, lora.map(|l| &l.o_proj), &o)
    }
}

/// One decoder layer: pre-norm attention and pre-norm SwiGLU MLP, both residual.
#[derive(Debug, Clone)]
struct DecoderLayer {
    input_layernorm: RmsNorm,
    self_attn: Attention,
    post_attention_layernorm: RmsNorm,
    mlp: SwiGlu,
}

impl DecoderLayer {
    fn new(cfg: &TextConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden_size;
        Ok(Self {
            input_layernorm: RmsNorm::new(d, cfg.rms_norm_eps, vb.pp("input_layernorm"))?,
            self_attn: Attention::new(cfg, vb.pp("self_attn"))?,
            post_attention_layernorm: RmsNorm::new(
                d,
                cfg.rms_norm_eps,
                vb.pp("post_attention_layernorm"),
            )?,
            mlp: SwiGlu::new(d, cfg.intermediate_size, false, vb.pp("mlp"))?,
        })
    }

    fn forward(
        &self,
        x: &Tensor,
        rope: (&Tensor, &Tensor),
        mask: Option<&Tensor>,
        lora: Option<&LayerLora>,
        cache: Option<&mut KvCache>,
    ) -> Result<Tensor> {
        let h =
            self.self_attn
                .forward(&self.input_layernorm.forward(x)?, rope, mask, lora, cache)?;
        let x = (x + h)?;
        Ok((&x
            + self
                .mlp
                .forward(&self.post_attention_layernorm.forward(&x)?)?)?)
    }
}

/// What one pass of the language model yields.
#[derive(Debug, Clone)]
pub struct TextOutput {
    /// The hidden states of the requested layer, [1, L, D].
    pub selected: Tensor,
    /// The final normed hidden states, [1, L, D] (the LM head's input).
    pub last: Tensor,
}

/// The language model (`model.*` or `model.language_model.*` in the checkpoint).
#[derive(Debug, Clone)]
pub struct TextModel {
    cfg: TextConfig,
    embed_tokens: Embedding,
    layers: Vec<DecoderLayer>,
    norm: RmsNorm,
    lm_head: Linear,
    rope: MultimodalRope,
}

impl TextModel {
    /// Loads the decoder from `vb`; the LM head from `lm_head` unless the embeddings are tied.
    pub fn new(cfg: &TextConfig, vb: VarBuilder, lm_head: VarBuilder) -> Result<Self> {
        let embed_tokens =
            candle_nn::embedding(cfg.vocab_size, cfg.hidden_size, vb.pp("embed_tokens"))?;
        let lm_head = if cfg.tie_word_embeddings {
            Linear::new(embed_tokens.embeddings().clone(), None)
        } else {
            candle_nn::linear_no_bias(cfg.hidden_size, cfg.vocab_size, lm_head)?
        };
        Ok(Self {
            layers: (0..cfg.num_hidden_layers)
                .map(|i| DecoderLayer::new(cfg, vb.pp("layers").pp(i)))
                .collect::<Result<_>>()?,
            norm: RmsNorm::new(cfg.hidden_size, cfg.rms_norm_eps, vb.pp("norm"))?,
            rope: MultimodalRope::new(cfg),
            cfg: cfg.clone(),
            embed_tokens,
            lm_head,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TextConfig {
        &self.cfg
    }

    /// Token embeddings [1, L, D] of `ids`.
    pub fn embed(&self, ids: &[u32], device: &Device) -> Result<Tensor> {
        if let Some(&bad) = ids.iter().find(|&&t| t as usize >= self.cfg.vocab_size) {
            return Err(BackboneError::Shape {
                what: format!("token id {bad}"),
                got: vec![bad as usize],
                expected: format!("an id below vocab_size = {}", self.cfg.vocab_size),
            });
        }
        let t = Tensor::new(ids, device)?.unsqueeze(0)?;
        Ok(self.embed_tokens.forward(&t)?)
    }

    /// LM logits [.., V] of normed hidden states.
    pub fn logits(&self, normed: &Tensor) -> Result<Tensor> {
        Ok(self.lm_head.forward(normed)?)
    }

    /// A fresh cache per layer.
    pub fn new_cache(&self) -> Vec<KvCache> {
        vec![KvCache::default(); self.layers.len()]
    }

    /// An expert LoRA over the attention projections of every layer (PEFT names under `vb`).
    pub fn new_lora(&self, cfg: &LoraConfig, vb: VarBuilder) -> Result<ExpertLora> {
        cfg.validate()?;
        let (d, hd) = (self.cfg.hidden_size, self.cfg.head_dim());
        let (q, kv) = (
            self.cfg.num_attention_heads * hd,
            self.cfg.num_key_value_heads * hd,
        );
        let layers = (0..self.layers.len())
            .map(|i| {
                let vb = vb.pp("layers").pp(i).pp("self_attn");
                Ok(LayerLora {
                    q_proj: LoraWeights::new(cfg, d, q, vb.pp("q_proj"))?,
                    k_proj: LoraWeights::new(cfg, d, kv, vb.pp("k_proj"))?,
                    v_proj: LoraWeights::new(cfg, d, kv, vb.pp("v_proj"))?,
                    o_proj: LoraWeights::new(cfg, q, d, vb.pp("o_proj"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ExpertLora { layers })
    }

    /// Runs the decoder over embeddings [1, L, D] at `positions` [3][L].
    ///
    /// `hidden_layer` counts as Hugging Face's `hidden_states`: 0 is the
    /// embeddings, k the output of layer k, `num_hidden_layers` the final
    /// normed states. With `caches`, keys and values are appended and the
    /// new tokens attend to everything cached before them.
    pub fn forward(
        &self,
        embeds: &Tensor,
        positions: &[Vec<i64>; 3],
        hidden_layer: usize,
        lora: Option<&ExpertLora>,
        mut caches: Option<&mut Vec<KvCache>>,
    ) -> Result<TextOutput> {
        let device = embeds.device();
        let l = embeds.dim(1)?;
        let offset = caches
            .as_ref()
            .and_then(|c| c.first())
            .map_or(0, KvCache::len);
        let (cos, sin) = self.rope.cos_sin(positions, device)?;
        let mask = if l > 1 {
            Some(causal_mask(l, offset, device)?)
        } else {
            None
        };
        let mut x = embeds.to_dtype(DType::F32)?;
        let mut selected = (hidden_layer == 0).then(|| x.clone());
        for (i, layer) in self.layers.iter().enumerate() {
            let cache = caches.as_mut().map(|c| &mut c[i]);
            x = layer.forward(
                &x,
                (&cos, &sin),
                mask.as_ref(),
                lora.map(|lo| &lo.layers[i]),
                cache,
            )?;
            if i + 1 == hidden_layer && hidden_layer < self.layers.len() {
                selected = Some(x.clone());
            }
        }
        let last = self.norm.forward(&x)?;
        Ok(TextOutput {
            selected: selected.unwrap_or_else(|| last.clone()),
            last,
        })
    }
}

/// Additive causal mask [L, offset + L]: query i sees keys up to offset + i.
fn causal_mask(l: usize, offset: usize, device: &Device) -> Result<Tensor> {
    let total = offset + l;
    let data: Vec<f32> = (0..l)
        .flat_map(|i| {
            (0..total).map(move |j| {
                if j > offset + i {
                    f32::NEG_INFINITY
                } else {
                    0.0
                }
            })
        })
        .collect();
    Ok(Tensor::from_vec(data, (l, total), device)?)
}

/// Index of the largest value (the first on ties, as `torch.argmax`).
pub fn argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold((0usize, f32::NEG_INFINITY), |acc, (i, &v)| {
            if v > acc.1 { (i, v) } else { acc }
        })
        .0
}

/// Hugging Face's repetition penalty: every token id in `seen` has its logit
/// divided by `penalty` if positive, multiplied if negative.
pub fn apply_repetition_penalty(logits: &mut [f32], seen: &[u32], penalty: f32) {
    if penalty == 1.0 {
        return;
    }
    let mut done = vec![false; logits.len()];
    for &t in seen {
        let t = t as usize;
        if t < logits.len() && !done[t] {
            done[t] = true;
            let v = &mut logits[t];
            *v = if *v < 0.0 { *v * penalty } else { *v / penalty };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repetition_penalty_applies_once_per_token_and_respects_sign() {
        let mut l = vec![2.0, -2.0, 1.0];
        apply_repetition_penalty(&mut l, &[0, 1, 0, 0], 2.0);
        assert_eq!(l, vec![1.0, -4.0, 1.0]);
        assert_eq!(argmax(&[1.0, 3.0, 3.0, -1.0]), 1);
    }

    #[test]
    fn causal_mask_with_offset_sees_the_cache() {
        let m = causal_mask(2, 3, &Device::Cpu)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(m[0][..4], [0.0, 0.0, 0.0, 0.0]);
        assert_eq!(m[0][4], f32::NEG_INFINITY);
        assert_eq!(m[1], vec![0.0; 5]);
    }
}
