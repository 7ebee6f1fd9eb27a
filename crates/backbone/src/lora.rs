//! Low-rank adapters on the backbone's attention projections.
//!
//! Each expert owns one [`ExpertLora`]: for every multimodal transformer layer
//! a pair (A [r, in], B [out, r]) per attention projection, so the projection
//! becomes `W x + (alpha / r) B A x`. B starts at zero, so a fresh LoRA leaves
//! the backbone unchanged. Tensor names follow PEFT:
//! `layers.{i}.self_attn.{q,k,v,o}_proj.lora_A.weight` and `.lora_B.weight`.

use candle_core::{Module, Tensor};
use candle_nn::{Linear, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::error::{BackboneError, Result};

/// Rank and scale of every expert's LoRA.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoraConfig {
    /// r, the rank of the update.
    pub rank: usize,
    /// alpha; the update is scaled by alpha / r.
    pub alpha: f64,
}

impl Default for LoraConfig {
    fn default() -> Self {
        Self {
            rank: 4,
            alpha: 8.0,
        }
    }
}

impl LoraConfig {
    /// Rejects a zero rank or a non-finite alpha.
    pub fn validate(&self) -> Result<()> {
        if self.rank == 0 {
            return Err(BackboneError::config(
                "lora.rank",
                self.rank,
                "must be at least 1",
            ));
        }
        if !self.alpha.is_finite() {
            return Err(BackboneError::config(
                "lora.alpha",
                self.alpha,
                "must be finite",
            ));
        }
        Ok(())
    }
}

/// One low-rank update of one linear map.
#[derive(Debug, Clone)]
pub struct LoraWeights {
    a: Tensor,
    b: Tensor,
    scale: f64,
}

impl LoraWeights {
    /// Creates A (Kaiming-uniform) and B (zeros) under `vb`.
    pub fn new(cfg: &LoraConfig, in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let a = vb.pp("lora_A").get_with_hints(
            (cfg.rank, in_dim),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_UNIFORM,
        )?;
        let b =
            vb.pp("lora_B")
                .get_with_hints((out_dim, cfg.rank), "weight", candle_nn::init::ZERO)?;
        Ok(Self {
            a,
            b,
            scale: cfg.alpha / cfg.rank as f64,
        })
    }

    /// `base(x) + scale * B A x` for x [.., in].
    pub fn apply(&self, base: &Linear, x: &Tensor) -> Result<Tensor> {
        let y = base.forward(x)?;
        let low = x
            .broadcast_matmul(&self.a.t()?)?
            .broadcast_matmul(&self.b.t()?)?;
        Ok((y + (low * self.scale)?)?)
    }
}

/// The four attention-projection updates of one layer.
#[derive(Debug, Clone)]
pub struct LayerLora {
    /// Query projection update.
    pub q_proj: LoraWeights,
    /// Key projection update.
    pub k_proj: LoraWeights,
    /// Value projection update.
    pub v_proj: LoraWeights,
    /// Output projection update.
    pub o_proj: LoraWeights,
}

/// One expert's LoRA state over all layers of the multimodal transformer.
#[derive(Debug, Clone)]
pub struct ExpertLora {
    /// One entry per layer.
    pub layers: Vec<LayerLora>,
}

impl ExpertLora {
    /// Creates the state for `n_layers` layers of width `hidden`.
    pub fn new(cfg: &LoraConfig, n_layers: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let layers = (0..n_layers)
            .map(|i| {
                let vb = vb.pp("layers").pp(i).pp("self_attn");
                Ok(LayerLora {
                    q_proj: LoraWeights::new(cfg, hidden, hidden, vb.pp("q_proj"))?,
                    k_proj: LoraWeights::new(cfg, hidden, hidden, vb.pp("k_proj"))?,
                    v_proj: LoraWeights::new(cfg, hidden, hidden, vb.pp("v_proj"))?,
                    o_proj: LoraWeights::new(cfg, hidden, hidden, vb.pp("o_proj"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }
}
