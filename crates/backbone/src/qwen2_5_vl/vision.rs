//! Qwen2.5-VL's vision tower: patch embedding, 2-D rotary embedding, window
//! attention blocks with a few full-attention blocks, and the 2x2 patch merger.
//!
//! Patches arrive grouped by merge block (see `preprocess`). The tower
//! reorders the merge blocks so that each attention window is contiguous,
//! runs the blocks (window blocks attend within a window, full blocks over
//! the whole image), merges every 2x2 block into one token of the language
//! model's width and restores row-major block order. The output row `i` is
//! the merged token at (i / (w / 2), i % (w / 2)) of the merged grid.

use candle_core::{Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder};

use super::config::VisionConfig;
use super::layers::{RmsNorm, SwiGlu, apply_rotary, attention, cos_sin};
use crate::error::{BackboneError, Result};

/// RMSNorm epsilon of every vision norm (fixed in the reference, not configured).
const VISION_EPS: f64 = 1e-6;

/// The attention layout of one image: window order and segment boundaries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WindowLayout {
    /// Merge-block indices (row-major) in window order.
    pub window_index: Vec<usize>,
    /// Patch offsets where windows start and end, `[0, .., patches]`, without empty windows.
    pub window_bounds: Vec<usize>,
}

impl WindowLayout {
    /// Windows of `window` x `window` merge blocks over a (t, h, w) patch grid.
    pub fn new(grid_thw: [usize; 3], merge: usize, window: usize) -> Self {
        let [t, h, w] = grid_thw;
        let (lh, lw) = (h / merge, w / merge);
        let unit = merge * merge;
        // As the reference: pad to whole windows (a full extra window when the
        // grid divides evenly; it is empty and dropped).
        let (nh, nw) = (
            (lh + window - lh % window) / window,
            (lw + window - lw % window) / window,
        );
        let mut window_index = Vec::with_capacity(t * lh * lw);
        let mut window_bounds = vec![0usize];
        for frame in 0..t {
            for wy in 0..nh {
                for wx in 0..nw {
                    let mut count = 0;
                    for y in wy * window..((wy + 1) * window).min(lh) {
                        for x in wx * window..((wx + 1) * window).min(lw) {
                            window_index.push(frame * lh * lw + y * lw + x);
                            count += 1;
                        }
                    }
                    if count > 0 {
                        let last = *window_bounds.last().unwrap_or(&0);
                        window_bounds.push(last + count * unit);
                    }
                }
            }
        }
        Self {
            window_index,
            window_bounds,
        }
    }
}

/// Self-attention of one vision block (fused `qkv`, output `proj`, both with bias).
#[derive(Debug, Clone)]
struct VisionAttention {
    qkv: Linear,
    proj: Linear,
    heads: usize,
}

impl VisionAttention {
    fn new(cfg: &VisionConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden_size;
        Ok(Self {
            qkv: candle_nn::linear(d, 3 * d, vb.pp("qkv"))?,
            proj: candle_nn::linear(d, d, vb.pp("proj"))?,
            heads: cfg.num_heads,
        })
    }

    /// x [N, C]; attention runs independently inside each `[bounds[i], bounds[i+1])`.
    fn forward(&self, x: &Tensor, cos: &Tensor, sin: &Tensor, bounds: &[usize]) -> Result<Tensor> {
        let (n, c) = x.dims2()?;
        let hd = c / self.heads;
        // [N, 3, H, hd] -> three [H, N, hd].
        let qkv = self.qkv.forward(x)?.reshape((n, 3, self.heads, hd))?;
        let part = |i: usize| -> Result<Tensor> {
            Ok(qkv
                .narrow(1, i, 1)?
                .squeeze(1)?
                .transpose(0, 1)?
                .contiguous()?)
        };
        let q = apply_rotary(&part(0)?, cos, sin)?;
        let k = apply_rotary(&part(1)?, cos, sin)?;
        let v = part(2)?;
        let mut outs = Vec::with_capacity(bounds.len().saturating_sub(1));
        for seg in bounds.windows(2) {
            let (start, len) = (seg[0], seg[1] - seg[0]);
            let o = attention(
                &q.narrow(1, start, len)?,
                &k.narrow(1, start, len)?,
                &v.narrow(1, start, len)?,
                None,
            )?;
            outs.push(o);
        }
        let o = Tensor::cat(&outs, 1)?.transpose(0, 1)?.reshape((n, c))?;
        Ok(self.proj.forward(&o)?)
    }
}

/// Pre-norm block: attention then SwiGLU MLP (with biases), RMSNorm before each.
#[derive(Debug, Clone)]
struct VisionBlock {
    norm1: RmsNorm,
    attn: VisionAttention,
    norm2: RmsNorm,
    mlp: SwiGlu,
}

impl VisionBlock {
    fn new(cfg: &VisionConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm1: RmsNorm::new(cfg.hidden_size, VISION_EPS, vb.pp("norm1"))?,
            attn: VisionAttention::new(cfg, vb.pp("attn"))?,
            norm2: RmsNorm::new(cfg.hidden_size, VISION_EPS, vb.pp("norm2"))?,
            mlp: SwiGlu::new(cfg.hidden_size, cfg.intermediate_size, true, vb.pp("mlp"))?,
        })
    }

    fn forward(&self, x: &Tensor, cos: &Tensor, sin: &Tensor, bounds: &[usize]) -> Result<Tensor> {
        let x = (x + self
            .attn
            .forward(&self.norm1.forward(x)?, cos, sin, bounds)?)?;
        Ok((&x + self.mlp.forward(&self.norm2.forward(&x)?)?)?)
    }
}

/// RMSNorm, then every 2x2 block of patches concatenated and mapped by Linear-GELU-Linear.
#[derive(Debug, Clone)]
struct PatchMerger {
    ln_q: RmsNorm,
    fc1: Linear,
    fc2: Linear,
    merged_dim: usize,
}

impl PatchMerger {
    fn new(cfg: &VisionConfig, vb: VarBuilder) -> Result<Self> {
        let merged_dim = cfg.hidden_size * cfg.spatial_merge_size * cfg.spatial_merge_size;
        Ok(Self {
            ln_q: RmsNorm::new(cfg.hidden_size, VISION_EPS, vb.pp("ln_q"))?,
            fc1: candle_nn::linear(merged_dim, merged_dim, vb.pp("mlp").pp("0"))?,
            fc2: candle_nn::linear(merged_dim, cfg.out_hidden_size, vb.pp("mlp").pp("2"))?,
            merged_dim,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = self.ln_q.forward(x)?;
        let n = x.dim(0)? * x.dim(1)? / self.merged_dim;
        let x = x.reshape((n, self.merged_dim))?;
        let x = self.fc1.forward(&x)?.gelu_erf()?;
        Ok(self.fc2.forward(&x)?)
    }
}

/// The vision tower (`visual.*` in the checkpoint).
#[derive(Debug, Clone)]
pub struct VisionTower {
    cfg: VisionConfig,
    patch_embed: Linear,
    blocks: Vec<VisionBlock>,
    merger: PatchMerger,
    inv_freq: Vec<f32>,
}

impl VisionTower {
    /// Loads the tower from `vb` (the `visual` prefix).
    pub fn new(cfg: &VisionConfig, vb: VarBuilder) -> Result<Self> {
        // The Conv3d with kernel = stride = patch is a linear map of the flattened patch.
        let w = vb.pp("patch_embed").pp("proj").get(
            (
                cfg.hidden_size,
                cfg.in_channels,
                cfg.temporal_patch_size,
                cfg.patch_size,
                cfg.patch_size,
            ),
            "weight",
        )?;
        let patch_embed = Linear::new(w.reshape((cfg.hidden_size, cfg.patch_dim()))?, None);
        let blocks = (0..cfg.depth)
            .map(|i| VisionBlock::new(cfg, vb.pp("blocks").pp(i)))
            .collect::<Result<_>>()?;
        // 2-D RoPE: head_dim / 4 frequencies per axis, as in the reference (f32).
        let spatial = cfg.head_dim() / 2;
        let inv_freq = (0..spatial / 2)
            .map(|j| (1.0 / cfg.rope_theta.powf((2 * j) as f64 / spatial as f64)) as f32)
            .collect();
        Ok(Self {
            cfg: cfg.clone(),
            patch_embed,
            blocks,
            merger: PatchMerger::new(cfg, vb.pp("merger"))?,
            inv_freq,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// Rotary angles [patches, head_dim / 2] in the preprocessor's patch order.
    fn rotary_angles(&self, grid_thw: [usize; 3]) -> Vec<f32> {
        let [t, h, w] = grid_thw;
        let m = self.cfg.spatial_merge_size;
        let nf = self.inv_freq.len();
        let mut angles = Vec::with_capacity(t * h * w * 2 * nf);
        for _ in 0..t {
            for bh in 0..h / m {
                for bw in 0..w / m {
                    for mh in 0..m {
                        for mw in 0..m {
                            let (row, col) = ((bh * m + mh) as f32, (bw * m + mw) as f32);
                            angles.extend(self.inv_freq.iter().map(|f| row * f));
                            angles.extend(self.inv_freq.iter().map(|f| col * f));
                        }
                    }
                }
            }
        }
        angles
    }

    /// pixel values [patches, patch_dim] of one image -> merged tokens [patches / 4, out_hidden].
    pub fn forward(&self, pixel_values: &Tensor, grid_thw: [usize; 3]) -> Result<Tensor> {
        let [t, h, w] = grid_thw;
        let m = self.cfg.spatial_merge_size;
        let n = t * h * w;
        if h % m != 0 || w % m != 0 || pixel_values.dims() != [n, self.cfg.patch_dim()] {
            return Err(BackboneError::Shape {
                what: format!("pixel values of grid {grid_thw:?}"),
                got: pixel_values.dims().to_vec(),
                expected: format!(
                    "[{n}, {}] with h and w divisible by {m}",
                    self.cfg.patch_dim()
                ),
            });
        }
        let device: &Device = pixel_values.device();
        let unit = m * m;
        let layout = WindowLayout::new(grid_thw, m, self.cfg.merged_window());
        // Patch order after moving whole merge blocks into window order.
        let patch_order: Vec<u32> = layout
            .window_index
            .iter()
            .flat_map(|&b| (0..unit).map(move |u| (b * unit + u) as u32))
            .collect();
        let order = Tensor::from_vec(patch_order.clone(), n, device)?;
        let x = self
            .patch_embed
            .forward(pixel_values)?
            .index_select(&order, 0)?;
        let angles = self.rotary_angles(grid_thw);
        let half = angles.len() / n;
        let reordered: Vec<f32> = patch_order
            .iter()
            .flat_map(|&p| {
                angles[p as usize * half..(p as usize + 1) * half]
                    .iter()
                    .copied()
            })
            .collect();
        let (cos, sin) = cos_sin(&reordered, n, device)?;
        let full: Vec<usize> = (0..=t).map(|i| i * h * w).collect();
        let mut x = x;
        for (i, block) in self.blocks.iter().enumerate() {
            let bounds = if self.cfg.fullatt_block_indexes.contains(&i) {
                &full
            } else {
                &layout.window_bounds
            };
            x = block.forward(&x, &cos, &sin, bounds)?;
        }
        let merged = self.merger.forward(&x)?;
        // Back to row-major merge-block order.
        let mut reverse = vec![0u32; layout.window_index.len()];
        for (pos, &b) in layout.window_index.iter().enumerate() {
            reverse[b] = pos as u32;
        }
        let reverse = Tensor::from_vec(reverse, layout.window_index.len(), device)?;
        Ok(merged.index_select(&reverse, 0)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_block_once_in_window_order() {
        // 12x18 patches -> 6x9 merge blocks -> 4x4-block windows: 2 rows x 3 columns.
        let l = WindowLayout::new([1, 12, 18], 2, 4);
        let mut seen = l.window_index.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..54).collect::<Vec<_>>());
        // Window sizes in blocks 16, 16, 4 / 8, 8, 2, four patches per block.
        assert_eq!(l.window_bounds, vec![0, 64, 128, 144, 176, 208, 216]);
        assert_eq!(&l.window_index[..5], &[0, 1, 2, 3, 9]);
    }
}
