//! Evaluation metrics, in the paper's and in Embodied-R1's conventions.
//!
//! * PIB: the point lies inside the box, edges included.
//! * PIM: Embodied-R1's Part-Afford rule, `mask[round(v), round(u)] > 0` at
//!   pixel (u, v) = ((W-1)x, (H-1)y).
//! * Trajectories in normalized coordinates (the paper): RMSE per coordinate
//!   and overall `sqrt(mean_t(dx^2 + dy^2))`, ADE (mean displacement), FDE
//!   (final displacement).
//! * VABench-V (Embodied-R1): pixels scaled by `x / W * 999`, both traces
//!   linearly resampled to `max(len_pred, len_gt)` points,
//!   `RMSE = sqrt(mean(dx^2 + dy^2))`, `MAE = mean((|dx| + |dy|) / 2)`.

use serde::Serialize;

use crate::error::Result;

/// Whether normalized point `p` lies in box `[x0, y0, x1, y1]` (inclusive).
pub fn point_in_box(p: [f32; 2], b: [f32; 4]) -> bool {
    p[0] >= b[0] && p[0] <= b[2] && p[1] >= b[1] && p[1] <= b[3]
}

/// A binary mask (row-major, `width * height` bytes, > 0 inside).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major values.
    pub data: Vec<u8>,
}

impl Mask {
    /// Whether pixel (u, v) rounded to the nearest integer is inside; outside the image is outside.
    pub fn contains_pixel(&self, u: f32, v: f32) -> bool {
        let (c, r) = (u.round(), v.round());
        if !(c >= 0.0 && r >= 0.0 && (c as usize) < self.width && (r as usize) < self.height) {
            return false;
        }
        self.data[r as usize * self.width + c as usize] > 0
    }
}

/// Point-in-mask for normalized `p`.
pub fn point_in_mask(p: [f32; 2], mask: &Mask) -> bool {
    mask.contains_pixel(
        p[0] * (mask.width - 1) as f32,
        p[1] * (mask.height - 1) as f32,
    )
}

/// Trajectory errors in normalized image coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrajectoryErrors {
    /// sqrt(mean_t dx^2).
    pub rmse_x: f64,
    /// sqrt(mean_t dy^2).
    pub rmse_y: f64,
    /// sqrt(mean_t (dx^2 + dy^2)).
    pub rmse: f64,
    /// mean_t |d_t|.
    pub ade: f64,
    /// |d_T|.
    pub fde: f64,
}

/// Errors of one predicted trajectory against ground truth of the same length.
pub fn trajectory_errors(pred: &[[f32; 2]], gt: &[[f32; 2]]) -> Result<TrajectoryErrors> {
    if pred.len() != gt.len() || gt.is_empty() {
        return Err(pvla_backbone::BackboneError::Shape {
            what: "predicted trajectory".into(),
            got: vec![pred.len()],
            expected: format!(
                "{} waypoints (non-empty, as many as the ground truth)",
                gt.len()
            ),
        }
        .into());
    }
    let n = gt.len() as f64;
    let (mut sx, mut sy, mut sd) = (0.0, 0.0, 0.0);
    for (p, g) in pred.iter().zip(gt) {
        let dx = f64::from(p[0] - g[0]);
        let dy = f64::from(p[1] - g[1]);
        sx += dx * dx;
        sy += dy * dy;
        sd += (dx * dx + dy * dy).sqrt();
    }
    let last = (
        f64::from(pred[pred.len() - 1][0] - gt[gt.len() - 1][0]),
        f64::from(pred[pred.len() - 1][1] - gt[gt.len() - 1][1]),
    );
    Ok(TrajectoryErrors {
        rmse_x: (sx / n).sqrt(),
        rmse_y: (sy / n).sqrt(),
        rmse: ((sx + sy) / n).sqrt(),
        ade: sd / n,
        fde: (last.0 * last.0 + last.1 * last.1).sqrt(),
    })
}

/// Linear resampling of a polyline to `n` points, evenly spaced in index.
pub fn resample_linear(points: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    if points.len() == 1 || n == 1 {
        return vec![points[0]; n];
    }
    (0..n)
        .map(|k| {
            let t = k as f64 * (points.len() - 1) as f64 / (n - 1) as f64;
            let i = (t.floor() as usize).min(points.len() - 2);
            let f = t - i as f64;
            [
                points[i][0] + f * (points[i + 1][0] - points[i][0]),
                points[i][1] + f * (points[i + 1][1] - points[i][1]),
            ]
        })
        .collect()
}

/// VABench-V errors (RMSE, MAE) on the 0..999 scale for traces in absolute pixels of a W x H image.
pub fn vabench_v(
    pred_px: &[[f64; 2]],
    gt_px: &[[f64; 2]],
    width: u32,
    height: u32,
) -> Result<(f64, f64)> {
    if pred_px.is_empty() || gt_px.is_empty() {
        return Err(pvla_backbone::BackboneError::Shape {
            what: "VABench-V traces".into(),
            got: vec![pred_px.len(), gt_px.len()],
            expected: "both non-empty".into(),
        }
        .into());
    }
    let scale = |t: &[[f64; 2]]| -> Vec<[f64; 2]> {
        t.iter()
            .map(|p| {
                [
                    p[0] / f64::from(width) * 999.0,
                    p[1] / f64::from(height) * 999.0,
                ]
            })
            .collect()
    };
    let n = pred_px.len().max(gt_px.len());
    let p = resample_linear(&scale(pred_px), n);
    let g = resample_linear(&scale(gt_px), n);
    let (mut sq, mut ab) = (0.0, 0.0);
    for (a, b) in p.iter().zip(&g) {
        let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
        sq += dx * dx + dy * dy;
        ab += (dx.abs() + dy.abs()) / 2.0;
    }
    Ok(((sq / n as f64).sqrt(), ab / n as f64))
}

/// A running rate (hits over trials).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Rate {
    /// Successes.
    pub hits: usize,
    /// Trials.
    pub total: usize,
}

impl Rate {
    /// Records one trial.
    pub fn record(&mut self, hit: bool) {
        self.hits += usize::from(hit);
        self.total += 1;
    }

    /// hits / total in percent (0 with no trials).
    pub fn percent(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            100.0 * self.hits as f64 / self.total as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pib_is_inclusive() {
        let b = [0.2, 0.2, 0.4, 0.4];
        assert!(point_in_box([0.2, 0.4], b));
        assert!(!point_in_box([0.41, 0.3], b));
    }

    #[test]
    fn pim_rounds_pixels_like_embodied_r1() {
        // 5 x 3 mask, only pixel (u=3, v=1) set. x = 0.7 -> u = 2.8 -> 3; y = 0.5 -> v = 1.
        let mut data = vec![0u8; 15];
        data[5 + 3] = 255;
        let m = Mask {
            width: 5,
            height: 3,
            data,
        };
        assert!(point_in_mask([0.7, 0.5], &m));
        assert!(!point_in_mask([0.6, 0.5], &m)); // u = 2.4 -> 2
        assert!(!m.contains_pixel(-0.6, 1.0));
    }

    #[test]
    fn trajectory_errors_hand_computed() {
        let gt = [[0.0, 0.0], [0.5, 0.5]];
        let pred = [[0.3, 0.4], [0.5, 0.5]];
        let e = trajectory_errors(&pred, &gt).unwrap();
        assert!((e.rmse_x - (0.09f64 / 2.0).sqrt()).abs() < 1e-6);
        assert!((e.rmse_y - (0.16f64 / 2.0).sqrt()).abs() < 1e-6);
        assert!((e.rmse - (0.25f64 / 2.0).sqrt()).abs() < 1e-6);
        assert!((e.ade - 0.25).abs() < 1e-6);
        assert!(e.fde.abs() < 1e-9);
        assert!(trajectory_errors(&pred[..1], &gt).is_err());
    }

    #[test]
    fn vabench_v_scales_resamples_and_scores() {
        // 999 x 999 image: scaling is the identity. gt has 3 points, pred 2: pred resampled
        // to [0,0], [5,0], [10,0]; gt [0,0], [5,3], [10,0] -> dy = 3 at the middle.
        let gt = [[0.0, 0.0], [5.0, 3.0], [10.0, 0.0]];
        let pred = [[0.0, 0.0], [10.0, 0.0]];
        let (rmse, mae) = vabench_v(&pred, &gt, 999, 999).unwrap();
        assert!((rmse - 3.0f64.sqrt()).abs() < 1e-9, "{rmse}");
        assert!((mae - 0.5).abs() < 1e-9, "{mae}");
    }
}
