//! Parts shared by Qwen2.5-VL's vision tower and language model: RMSNorm,
//! the SwiGLU MLP, rotary embeddings and softmax attention over one segment.
//!
//! All of them are composed from differentiable candle operations so that
//! LoRA on the language model can be trained through them.

use candle_core::{D, DType, Module, Tensor};
use candle_nn::{Linear, VarBuilder};

use crate::error::Result;

/// Root-mean-square normalisation with a learned scale (`weight`).
#[derive(Debug, Clone)]
pub struct RmsNorm {
    weight: Tensor,
    eps: f64,
}

impl RmsNorm {
    /// Loads `weight` [dim].
    pub fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", candle_nn::init::ONE)?,
            eps,
        })
    }

    /// `weight * x / sqrt(mean(x^2) + eps)` over the last dimension.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = x.to_dtype(DType::F32)?;
        let rms = (x.sqr()?.mean_keepdim(D::Minus1)? + self.eps)?.sqrt()?;
        Ok(x.broadcast_div(&rms)?.broadcast_mul(&self.weight)?)
    }
}

/// `down(silu(gate(x)) * up(x))`.
#[derive(Debug, Clone)]
pub struct SwiGlu {
    gate_proj: Linear,
    up_proj: Linear,
    down_proj: Linear,
}

impl SwiGlu {
    /// Loads `gate_proj`, `up_proj` [hidden, dim] and `down_proj` [dim, hidden], with biases if `bias`.
    pub fn new(dim: usize, hidden: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let linear = |i, o, name: &str| {
            if bias {
                candle_nn::linear(i, o, vb.pp(name))
            } else {
                candle_nn::linear_no_bias(i, o, vb.pp(name))
            }
        };
        Ok(Self {
            gate_proj: linear(dim, hidden, "gate_proj")?,
            up_proj: linear(dim, hidden, "up_proj")?,
            down_proj: linear(hidden, dim, "down_proj")?,
        })
    }

    /// Applies the MLP to the last dimension.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let gate = candle_nn::ops::silu(&self.gate_proj.forward(x)?)?;
        let up = self.up_proj.forward(x)?;
        Ok(self.down_proj.forward(&(gate * up)?)?)
    }
}

/// Rotary embedding with the "rotate half" convention: `x cos + rotate_half(x) sin`,
/// `rotate_half([a, b]) = [-b, a]`. x is [.., L, d], cos and sin are [L, d].
pub fn apply_rotary(x: &Tensor, cos: &Tensor, sin: &Tensor) -> Result<Tensor> {
    let d = x.dim(D::Minus1)?;
    let x1 = x.narrow(D::Minus1, 0, d / 2)?;
    let x2 = x.narrow(D::Minus1, d / 2, d / 2)?;
    let rotated = Tensor::cat(&[x2.neg()?, x1], D::Minus1)?;
    Ok((x.broadcast_mul(cos)? + rotated.broadcast_mul(sin)?)?)
}

/// Scaled dot-product attention, q [.., Lq, d], k and v [.., Lk, d], an additive mask [Lq, Lk].
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
    let scale = 1.0 / (q.dim(D::Minus1)? as f64).sqrt();
    let mut scores = (q.matmul(&k.t()?)? * scale)?;
    if let Some(mask) = mask {
        scores = scores.broadcast_add(mask)?;
    }
    let weights = crate::layers::softmax(&scores)?;
    Ok(weights.matmul(v)?)
}

/// cos and sin [rows, 2 * angles.len() / rows] of row-major angles [rows, n], each row
/// duplicated over both halves of the rotated dimension.
pub fn cos_sin(
    angles: &[f32],
    rows: usize,
    device: &candle_core::Device,
) -> Result<(Tensor, Tensor)> {
    let half = angles.len() / rows;
    let t = Tensor::from_slice(angles, (rows, half), device)?;
    let t = Tensor::cat(&[&t, &t], 1)?;
    Ok((t.cos()?, t.sin()?))
}
