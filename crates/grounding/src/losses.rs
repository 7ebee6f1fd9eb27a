//! Training objectives (paper, Method 3.3).
//!
//! `L = l_pt L_pt + l_box L_box + l_ofg L_ofg + l_vtg L_vtg + l_aux L_aux`,
//! plus, for source-conditioned OFG, `l_rank L_rank + l_suppress L_suppress`.
//! Points and trajectories use SmoothL1; OFG uses MSE against a Gaussian
//! keypoint target and class-balanced BCE-with-logits against the dense
//! source mask; ranking asks the source region to outscore the distractor
//! region by a margin and suppression pushes distractor logits down.

use candle_core::{D, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// The lambdas of the weighted objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossWeights {
    /// Pointing SmoothL1.
    pub pt: f64,
    /// Distance of the predicted point to the target box (0 inside).
    pub r#box: f64,
    /// OFG heatmap (Gaussian MSE + mask BCE).
    pub ofg: f64,
    /// Weight of the class-balanced mask BCE inside L_ofg (the Gaussian MSE has weight 1).
    pub ofg_mask: f64,
    /// VTG SmoothL1.
    pub vtg: f64,
    /// Attention-readout cross-entropy (the ablation's own objective).
    pub aux: f64,
    /// Pointing's pixel path: cross-entropy of its heatmap against the
    /// normalized Gaussian around the target, so the soft-argmax reads one
    /// peak, not the mean of several.
    pub pt_heatmap: f64,
    /// Pointing: how deep the point lies inside another object's box (the
    /// scene's other candidates and clutter: the in-scene negatives).
    pub pt_negative: f64,
    /// Source-over-distractor ranking.
    pub rank: f64,
    /// Distractor suppression.
    pub suppress: f64,
    /// SmoothL1 transition point beta.
    pub smooth_l1_beta: f64,
    /// Ranking margin in logits.
    pub rank_margin: f64,
    /// Gaussian keypoint target standard deviation, in heatmap cells.
    pub gaussian_sigma: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            pt: 1.0,
            r#box: 0.0,
            ofg: 1.0,
            ofg_mask: 0.5,
            vtg: 1.0,
            aux: 1.0,
            pt_heatmap: 1.0,
            pt_negative: 0.0,
            rank: 0.1,
            suppress: 0.1,
            smooth_l1_beta: 0.05,
            rank_margin: 1.0,
            gaussian_sigma: 1.5,
        }
    }
}

/// Mean SmoothL1: 0.5 d^2 / beta where |d| < beta, else |d| - 0.5 beta.
pub fn smooth_l1(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let quad = (d.sqr()? * (0.5 / beta))?;
    let lin = (&d - 0.5 * beta)?;
    let small = d.lt(beta)?;
    Ok(small.where_cond(&quad, &lin)?.mean_all()?)
}

/// Mean distance from points [B, 2] to boxes [B, 4] (x0, y0, x1, y1); 0 inside.
pub fn box_distance(points: &Tensor, boxes: &Tensor) -> Result<Tensor> {
    let lo = boxes.narrow(1, 0, 2)?;
    let hi = boxes.narrow(1, 2, 2)?;
    let below = (&lo - points)?.relu()?;
    let above = (points - &hi)?.relu()?;
    let gap = (below + above)?;
    Ok((gap.sqr()?.sum(1)? + 1e-12)?.sqrt()?.mean_all()?)
}

/// Cross-entropy of heatmap logits [B, H, W] against non-negative targets
/// [B, H, W] normalized per sample to a distribution: the mean over samples
/// of `-sum_c t_c log softmax(logits)_c`.
pub fn heatmap_cross_entropy(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    let b = logits.dim(0)?;
    let logp = log_softmax(&logits.flatten_from(1)?)?;
    let t = targets.flatten_from(1)?;
    let t = t.broadcast_div(&(t.sum_keepdim(1)? + 1e-12)?)?;
    Ok(((t * logp)?.sum_all()?.neg()? / b.max(1) as f64)?)
}

/// In-scene negatives of a point head: points [B, 2] against up to K boxes
/// per sample, [B, K, 4] with a validity mask [B, K] (1 = a negative box).
/// Each point's depth inside a box is its distance to the nearest edge (0
/// outside); the loss is the mean over samples of the summed depths, so its
/// gradient pushes a point out of every box it should not be in.
pub fn negative_box_depth(points: &Tensor, boxes: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let p = points.unsqueeze(1)?; // [B, 1, 2]
    let lo = boxes.narrow(2, 0, 2)?;
    let hi = boxes.narrow(2, 2, 2)?;
    let from_lo = p.broadcast_sub(&lo)?; // [B, K, 2]
    let to_hi = hi.broadcast_sub(&p)?;
    let depth = Tensor::cat(&[from_lo, to_hi], 2)?.min(2)?.relu()?; // [B, K]
    let b = points.dim(0)?.max(1) as f64;
    Ok(((depth * valid)?.sum_all()? / b)?)
}

/// Gaussian keypoint targets [B, H_o, W_o] peaking at 1 on each point's cell (j = x (W_o-1), i = y (H_o-1)).
pub fn gaussian_targets(
    points: &[[f32; 2]],
    h: usize,
    w: usize,
    sigma: f64,
    device: &Device,
) -> Result<Tensor> {
    let mut data = Vec::with_capacity(points.len() * h * w);
    for p in points {
        let (cx, cy) = (
            f64::from(p[0]) * (w - 1) as f64,
            f64::from(p[1]) * (h - 1) as f64,
        );
        for i in 0..h {
            for j in 0..w {
                let d2 = (j as f64 - cx).powi(2) + (i as f64 - cy).powi(2);
                data.push((-d2 / (2.0 * sigma * sigma)).exp() as f32);
            }
        }
    }
    Ok(Tensor::from_vec(data, (points.len(), h, w), device)?)
}

/// Mean squared error.
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    Ok((pred - target)?.sqr()?.mean_all()?)
}

/// Element-wise BCE with logits, stable: max(x, 0) - x y + log(1 + exp(-|x|)).
fn bce_elements(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let softplus_neg_abs = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    Ok(((logits.relu()? - (logits * target)?)? + softplus_neg_abs)?)
}

/// Class-balanced BCE with logits: each sample's positives and negatives carry half the weight each.
pub fn balanced_bce(logits: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let per = bce_elements(logits, mask)?.flatten_from(1)?; // [B, P]
    let m = mask.flatten_from(1)?;
    let n = m.dim(1)? as f64;
    let pos = m.sum_keepdim(1)?;
    let neg = (n - &pos)?;
    // w_pos = 1 / (2 n_pos), w_neg = 1 / (2 n_neg); a class absent from a sample gets no weight.
    let w_pos = ((pos * 2.0)?.maximum(1.0)?.recip()? * m.max_keepdim(1)?)?;
    let has_neg = (1.0 - m.min_keepdim(1)?)?;
    let w_neg = ((neg * 2.0)?.maximum(1.0)?.recip()? * has_neg)?;
    let w = (m.broadcast_mul(&w_pos)? + (1.0 - &m)?.broadcast_mul(&w_neg)?)?;
    Ok((per * w)?.sum(1)?.mean_all()?)
}

fn masked_mean_2d(x: &Tensor, m: &Tensor) -> Result<Tensor> {
    let s = (x * m)?.flatten_from(1)?.sum(1)?;
    let n = m.flatten_from(1)?.sum(1)?.maximum(1.0)?;
    Ok((s / n)?)
}

/// Source-over-distractor ranking: relu(margin - (mean_src - mean_dis)), over samples with distractors.
///
/// `source` and `distractor` are [B, H_o, W_o] region masks; a sample whose
/// distractor mask is empty contributes nothing.
pub fn ranking(
    logits: &Tensor,
    source: &Tensor,
    distractor: &Tensor,
    margin: f64,
) -> Result<Tensor> {
    let s = masked_mean_2d(logits, source)?;
    let d = masked_mean_2d(logits, distractor)?;
    let active = distractor.flatten_from(1)?.max(1)?;
    let hinge = ((margin - (s - d)?)?.relu()? * &active)?;
    Ok((hinge.sum_all()? / active.sum_all()?.maximum(1.0)?)?)
}

/// Distractor suppression: mean BCE towards 0 over distractor cells.
pub fn suppression(logits: &Tensor, distractor: &Tensor) -> Result<Tensor> {
    let zeros = logits.zeros_like()?;
    let per = bce_elements(logits, &zeros)?;
    let total = (per * distractor)?.sum_all()?;
    Ok((total / distractor.sum_all()?.maximum(1.0)?)?)
}

/// Cross-entropy of scores [B, K] against class indices [B].
pub fn cross_entropy(scores: &Tensor, target: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::loss::cross_entropy(scores, target)?)
}

/// Log-softmax over the last dimension (differentiable composition).
pub fn log_softmax(x: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::log_softmax(x, D::Minus1)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32], shape: &[usize]) -> Tensor {
        Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
    }

    fn scalar(x: Tensor) -> f32 {
        x.to_scalar::<f32>().unwrap()
    }

    #[test]
    fn smooth_l1_matches_hand_values() {
        // d = 0.02 (quadratic: 0.5 * 0.0004 / 0.05 = 0.004) and d = 0.3 (linear: 0.3 - 0.025 = 0.275).
        let l = smooth_l1(&t(&[0.52, 0.3], &[1, 2]), &t(&[0.5, 0.0], &[1, 2]), 0.05).unwrap();
        assert!((scalar(l) - (0.004 + 0.275) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn box_distance_is_zero_inside_and_euclidean_outside() {
        let boxes = t(&[0.2, 0.2, 0.4, 0.4, 0.2, 0.2, 0.4, 0.4], &[2, 4]);
        let l = box_distance(&t(&[0.3, 0.3, 0.7, 0.8], &[2, 2]), &boxes).unwrap();
        assert!((scalar(l) - 0.5 / 2.0).abs() < 1e-5); // (0, hypot(0.3, 0.4)) / 2
    }

    #[test]
    fn heatmap_cross_entropy_is_least_at_the_target() {
        // Uniform logits over 4 cells: ln 4 whatever the target; logits peaked
        // where the target is give less.
        let target = t(&[0.0, 2.0, 0.0, 0.0], &[1, 2, 2]);
        let ce = |logits: &[f32]| {
            scalar(heatmap_cross_entropy(&t(logits, &[1, 2, 2]), &target).unwrap())
        };
        let uniform = ce(&[0.0; 4]);
        assert!((uniform - 4f32.ln()).abs() < 1e-6);
        assert!(ce(&[0.0, 3.0, 0.0, 0.0]) < uniform && uniform < ce(&[3.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn negative_box_depth_is_the_distance_to_the_nearest_edge_inside() {
        // Sample 0: inside box 0 (0.05 from its left edge), outside box 1; sample 1: box 0
        // is padding (invalid), inside box 1 0.1 from its bottom edge.
        let points = t(&[0.25, 0.5, 0.5, 0.8], &[2, 2]);
        let boxes = t(
            &[
                0.2, 0.2, 0.8, 0.8, 0.9, 0.9, 1.0, 1.0, //
                0.0, 0.0, 1.0, 1.0, 0.3, 0.5, 0.7, 0.9,
            ],
            &[2, 2, 4],
        );
        let valid = t(&[1.0, 1.0, 0.0, 1.0], &[2, 2]);
        let l = negative_box_depth(&points, &boxes, &valid).unwrap();
        assert!((scalar(l) - (0.05 + 0.1) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn gaussian_target_peaks_at_the_point_cell() {
        let g = gaussian_targets(&[[0.5, 1.0]], 3, 5, 1.0, &Device::Cpu).unwrap();
        let v = g.to_vec3::<f32>().unwrap();
        assert!((v[0][2][2] - 1.0).abs() < 1e-6);
        assert!((v[0][2][3] - (-0.5f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn balanced_bce_weights_each_class_by_half() {
        // One positive among four cells, logits all 0: every element's BCE is ln 2; the
        // balanced sum is ln 2 (1/2 from the positive, 3 * 1/6 from the negatives).
        let l = balanced_bce(
            &t(&[0.0; 4], &[1, 2, 2]),
            &t(&[1.0, 0.0, 0.0, 0.0], &[1, 2, 2]),
        )
        .unwrap();
        assert!((scalar(l) - 2f32.ln()).abs() < 1e-6);
    }

    #[test]
    fn ranking_and_suppression_hand_values() {
        let logits = t(&[2.0, 0.0, 1.5, 0.0], &[1, 2, 2]);
        let src = t(&[1.0, 0.0, 0.0, 0.0], &[1, 2, 2]);
        let dis = t(&[0.0, 0.0, 1.0, 0.0], &[1, 2, 2]);
        // margin 1 - (2 - 1.5) = 0.5
        assert!((scalar(ranking(&logits, &src, &dis, 1.0).unwrap()) - 0.5).abs() < 1e-6);
        // softplus(1.5)
        let sp = (1.0f32 + 1.5f32.exp()).ln();
        assert!((scalar(suppression(&logits, &dis).unwrap()) - sp).abs() < 1e-5);
        // No distractors: ranking contributes 0.
        assert_eq!(
            scalar(ranking(&logits, &src, &t(&[0.0; 4], &[1, 2, 2]), 1.0).unwrap()),
            0.0
        );
    }
}
