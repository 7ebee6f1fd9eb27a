//! The Grounding Adapter (paper, Method 3.1).
//!
//! ```text
//! X_e = W_h H_mm + P_e
//! A_e = softmax((Q_e W_Q)(X_e W_K)^T / sqrt(d))
//! G_e = FFN_e(A_e X_e W_V),      g_e = Pool(G_e)   (mean over the queries)
//! ```
//! One adapter body (W_h, P, W_Q, W_K, W_V, FFN) is shared by the experts;
//! each expert brings its own learned queries Q_e ([`ExpertQueries`], 8 by
//! default). With `heads = 1` (the default) the attention is exactly the
//! single-head equation above; more heads split d as usual and average A_e
//! over heads for readout.
//!
//! Tensor names (file `adapter.safetensors`): `w_h.{weight,bias}`,
//! `pos.weight` [max_positions, d], `w_q.weight`, `w_k.weight`, `w_v.weight`
//! [d, d] (no bias), `ffn.fc1.*`, `ffn.fc2.*`, and per expert
//! `queries.{expert}` [n_queries, d].

use candle_core::{Module, Tensor};
use candle_nn::{Embedding, Linear, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::error::{GroundingError, Result};
use pvla_backbone::layers::{Mlp, key_padding_mask, softmax};

/// Sizes of the adapter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdapterConfig {
    /// d, the grounding width.
    pub dim: usize,
    /// Learned queries per expert.
    pub queries: usize,
    /// Attention heads (1 = the paper's single-head equation).
    pub heads: usize,
    /// FFN width.
    pub ffn: usize,
    /// Longest H_mm the position table P covers.
    pub max_positions: usize,
}

impl Default for AdapterConfig {
    fn default() -> Self {
        Self {
            dim: 128,
            queries: 8,
            heads: 1,
            ffn: 256,
            max_positions: 320,
        }
    }
}

impl AdapterConfig {
    /// Rejects sizes the adapter cannot be built with.
    pub fn validate(&self) -> Result<()> {
        if self.queries == 0 {
            return Err(GroundingError::config(
                "adapter.queries",
                self.queries,
                "must be at least 1",
            ));
        }
        if self.heads == 0 || !self.dim.is_multiple_of(self.heads) {
            return Err(GroundingError::config(
                "adapter.dim",
                self.dim,
                &format!("must be divisible by the {} heads", self.heads),
            ));
        }
        Ok(())
    }
}

/// One expert's learned queries Q_e [n_queries, d].
#[derive(Debug, Clone)]
pub struct ExpertQueries {
    q: Tensor,
}

impl ExpertQueries {
    /// Creates `queries.{name}` under `vb` (the adapter root).
    pub fn new(cfg: &AdapterConfig, name: &str, vb: VarBuilder) -> Result<Self> {
        let q = vb.pp("queries").get_with_hints(
            (cfg.queries, cfg.dim),
            name,
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        )?;
        Ok(Self { q })
    }
}

/// What the adapter produces for one expert.
#[derive(Debug, Clone)]
pub struct AdapterOutput {
    /// X_e [B, N, d].
    pub projected: Tensor,
    /// G_e [B, n_queries, d].
    pub grounded: Tensor,
    /// g_e [B, d].
    pub pooled: Tensor,
    /// Pre-softmax attention scores, mean over heads, [B, n_queries, N] (padding at -1e9).
    pub scores: Tensor,
}

/// The shared adapter body.
#[derive(Debug, Clone)]
pub struct GroundingAdapter {
    w_h: Linear,
    pos: Embedding,
    w_q: Linear,
    w_k: Linear,
    w_v: Linear,
    ffn: Mlp,
    cfg: AdapterConfig,
}

impl GroundingAdapter {
    /// Builds the body for backbone width `hidden`.
    pub fn new(cfg: AdapterConfig, hidden: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.dim;
        Ok(Self {
            w_h: candle_nn::linear(hidden, d, vb.pp("w_h"))?,
            pos: candle_nn::embedding(cfg.max_positions, d, vb.pp("pos"))?,
            w_q: candle_nn::linear_no_bias(d, d, vb.pp("w_q"))?,
            w_k: candle_nn::linear_no_bias(d, d, vb.pp("w_k"))?,
            w_v: candle_nn::linear_no_bias(d, d, vb.pp("w_v"))?,
            ffn: Mlp::new(d, cfg.ffn, d, vb.pp("ffn"))?,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &AdapterConfig {
        &self.cfg
    }

    /// hidden [B, N, D], key_mask [B, N] (1 real, 0 pad), the expert's queries.
    pub fn forward(
        &self,
        hidden: &Tensor,
        key_mask: &Tensor,
        queries: &ExpertQueries,
    ) -> Result<AdapterOutput> {
        let (b, n, _) = hidden.dims3()?;
        if n > self.cfg.max_positions {
            return Err(pvla_backbone::BackboneError::Shape {
                what: "H_mm".into(),
                got: hidden.dims().to_vec(),
                expected: format!(
                    "at most adapter.max_positions = {} tokens",
                    self.cfg.max_positions
                ),
            }
            .into());
        }
        let pos = self
            .pos
            .forward(&Tensor::arange(0u32, n as u32, hidden.device())?)?;
        let x = self.w_h.forward(hidden)?.broadcast_add(&pos)?; // X_e
        let (nq, d) = queries.q.dims2()?;
        let h = self.cfg.heads;
        let hd = d / h;
        let split = |t: Tensor, l: usize| -> Result<Tensor> {
            Ok(t.reshape((b, l, h, hd))?.transpose(1, 2)?.contiguous()?)
        };
        let q = split(
            self.w_q
                .forward(&queries.q)?
                .unsqueeze(0)?
                .broadcast_as((b, nq, d))?
                .contiguous()?,
            nq,
        )?;
        let k = split(self.w_k.forward(&x)?, n)?;
        let v = split(self.w_v.forward(&x)?, n)?;
        let scores = (q.matmul(&k.t()?)? / (hd as f64).sqrt())?
            .broadcast_add(&key_padding_mask(key_mask)?)?;
        let att = softmax(&scores)?;
        let z = att.matmul(&v)?.transpose(1, 2)?.reshape((b, nq, d))?;
        let grounded = self.ffn.forward(&z)?;
        let pooled = grounded.mean(1)?;
        Ok(AdapterOutput {
            projected: x,
            grounded,
            pooled,
            scores: scores.mean(1)?,
        })
    }
}
