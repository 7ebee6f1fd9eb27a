//! Small differentiable building blocks shared by the backbone, the adapter and the heads.
//!
//! candle-nn's fused layer-norm and softmax kernels have no backward pass, so
//! the training path uses the composed forms here.

use candle_core::{D, DType, Module, Tensor};
use candle_nn::{Linear, VarBuilder};

use crate::error::Result;
use crate::lora::LayerLora;

/// Layer normalisation with PyTorch's tensor names (`weight`, `bias`).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    /// Creates a layer norm over the last dimension of size `dim`.
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", candle_nn::init::ONE)?,
            bias: vb.get_with_hints(dim, "bias", candle_nn::init::ZERO)?,
        })
    }

    /// Normalises over the last dimension.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(candle_nn::ops::layer_norm_slow(
            x,
            &self.weight,
            &self.bias,
            1e-5,
        )?)
    }
}

/// Softmax over the last dimension, differentiable.
pub fn softmax(x: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::softmax(x, D::Minus1)?)
}

/// Two linear maps with a GELU between (the transformer FFN).
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    /// `dim -> hidden -> out`.
    pub fn new(dim: usize, hidden: usize, out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: candle_nn::linear(dim, hidden, vb.pp("fc1"))?,
            fc2: candle_nn::linear(hidden, out, vb.pp("fc2"))?,
        })
    }

    /// Applies the FFN to the last dimension.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)?)
    }
}

/// Keys and values cached across decoding steps, [B, heads, L, head_dim].
#[derive(Debug, Clone, Default)]
pub struct KvCache {
    kv: Option<(Tensor, Tensor)>,
}

impl KvCache {
    /// How many positions are cached.
    pub fn len(&self) -> usize {
        self.kv.as_ref().map_or(0, |(k, _)| k.dim(2).unwrap_or(0))
    }

    /// Whether nothing is cached yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Append this step's keys and values [B, heads, L, head_dim]; returns
    /// all keys and values so far.
    pub(crate) fn append(&mut self, k: Tensor, v: Tensor) -> Result<(Tensor, Tensor)> {
        let kv = match self.kv.take() {
            None => (k, v),
            Some((pk, pv)) => (Tensor::cat(&[pk, k], 2)?, Tensor::cat(&[pv, v], 2)?),
        };
        self.kv = Some(kv.clone());
        Ok(kv)
    }
}

/// Multi-head self-attention with q/k/v/o projections that LoRA can update.
#[derive(Debug, Clone)]
pub struct SelfAttention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    heads: usize,
}

fn project(base: &Linear, lora: Option<&crate::lora::LoraWeights>, x: &Tensor) -> Result<Tensor> {
    match lora {
        Some(l) => l.apply(base, x),
        None => Ok(base.forward(x)?),
    }
}

impl SelfAttention {
    /// `dim` must be divisible by `heads`.
    pub fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            q_proj: candle_nn::linear(dim, dim, vb.pp("q_proj"))?,
            k_proj: candle_nn::linear(dim, dim, vb.pp("k_proj"))?,
            v_proj: candle_nn::linear(dim, dim, vb.pp("v_proj"))?,
            o_proj: candle_nn::linear(dim, dim, vb.pp("o_proj"))?,
            heads,
        })
    }

    fn split(&self, x: &Tensor) -> Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        Ok(x.reshape((b, l, self.heads, d / self.heads))?
            .transpose(1, 2)?
            .contiguous()?)
    }

    /// x [B, L, D]; `mask` additive, broadcastable to [B, heads, L, L_total];
    /// with a cache, new keys/values are appended and attention spans all of them.
    pub fn forward(
        &self,
        x: &Tensor,
        mask: Option<&Tensor>,
        lora: Option<&LayerLora>,
        cache: Option<&mut KvCache>,
    ) -> Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        let q = self.split(&project(&self.q_proj, lora.map(|l| &l.q_proj), x)?)?;
        let k = self.split(&project(&self.k_proj, lora.map(|l| &l.k_proj), x)?)?;
        let v = self.split(&project(&self.v_proj, lora.map(|l| &l.v_proj), x)?)?;
        let (k, v) = match cache {
            Some(cache) => cache.append(k, v)?,
            None => (k, v),
        };
        let scale = 1.0 / ((d / self.heads) as f64).sqrt();
        let mut att = (q.matmul(&k.t()?)? * scale)?;
        if let Some(m) = mask {
            att = att.broadcast_add(m)?;
        }
        let att = softmax(&att)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, l, d))?;
        project(&self.o_proj, lora.map(|l| &l.o_proj), &y)
    }
}

/// A pre-norm transformer block: x + Attn(LN x), then x + MLP(LN x).
#[derive(Debug, Clone)]
pub struct Block {
    ln1: LayerNorm,
    self_attn: SelfAttention,
    ln2: LayerNorm,
    mlp: Mlp,
}

impl Block {
    /// A block of width `dim` with `heads` heads and an FFN of width `ffn`.
    pub fn new(dim: usize, heads: usize, ffn: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            ln1: LayerNorm::new(dim, vb.pp("ln1"))?,
            self_attn: SelfAttention::new(dim, heads, vb.pp("self_attn"))?,
            ln2: LayerNorm::new(dim, vb.pp("ln2"))?,
            mlp: Mlp::new(dim, ffn, dim, vb.pp("mlp"))?,
        })
    }

    /// See [`SelfAttention::forward`] for the arguments.
    pub fn forward(
        &self,
        x: &Tensor,
        mask: Option<&Tensor>,
        lora: Option<&LayerLora>,
        cache: Option<&mut KvCache>,
    ) -> Result<Tensor> {
        let x = (x + self
            .self_attn
            .forward(&self.ln1.forward(x)?, mask, lora, cache)?)?;
        Ok((&x + self.mlp.forward(&self.ln2.forward(&x)?)?)?)
    }
}

/// Additive causal mask [1, 1, L, offset + L]: query i sees keys 0..=offset + i.
pub fn causal_mask(l: usize, offset: usize, device: &candle_core::Device) -> Result<Tensor> {
    let total = offset + l;
    let data: Vec<f32> = (0..l)
        .flat_map(|i| {
            (0..total).map(move |j| {
                if j <= offset + i {
                    0.0
                } else {
                    f32::NEG_INFINITY
                }
            })
        })
        .collect();
    Ok(Tensor::from_vec(data, (1, 1, l, total), device)?)
}

/// Additive key-padding mask [B, 1, 1, N] from a [B, N] mask of ones and zeros.
pub fn key_padding_mask(key_mask: &Tensor) -> Result<Tensor> {
    let (b, n) = key_mask.dims2()?;
    // (m - 1) * 1e9: 0 for real tokens, -1e9 for padding (finite, so an all-pad row stays NaN-free).
    Ok((key_mask.to_dtype(DType::F32)?.affine(1e9, -1e9)?).reshape((b, 1, 1, n))?)
}
