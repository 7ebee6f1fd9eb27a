//! The mapping between normalized image coordinates and pixels, and the
//! normalized position of a heatmap's peak, exactly as the paper writes them.
//!
//! Convention: integer pixel coordinates are pixel *centres*; the centre of
//! the first column is u = 0 and of the last one u = W - 1. A normalized
//! point (x, y) in [0, 1]^2 (x right, y down) is the pixel
//! (u, v) = ((W - 1) x, (H - 1) y), so the corners (0, 0) and (1, 1) are the
//! centres of the top-left and bottom-right pixels.
//!
//! A side of length 1 maps every x to u = 0 (defined, no division); the
//! inverse mapping (pixel -> normalized) is then ambiguous and is an error.

use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};

/// A point in normalized image coordinates: x right, y down, both in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "[f64; 2]", into = "[f64; 2]")]
pub struct NormalizedPoint {
    x: f64,
    y: f64,
}

impl NormalizedPoint {
    /// A normalized point; each coordinate must be finite and in [0, 1].
    ///
    /// ```
    /// use pvla_geometry::NormalizedPoint;
    /// let p = NormalizedPoint::new(0.25, 1.0).unwrap();
    /// assert_eq!((p.x(), p.y()), (0.25, 1.0));
    /// assert!(NormalizedPoint::new(1.5, 0.0).is_err());
    /// ```
    pub fn new(x: f64, y: f64) -> Result<Self> {
        for (axis, value) in [('x', x), ('y', y)] {
            // `contains` is false for NaN, so NaN is rejected here too.
            if !(0.0..=1.0).contains(&value) {
                return Err(GeometryError::NormalizedOutOfRange { axis, value });
            }
        }
        Ok(Self { x, y })
    }

    pub fn x(self) -> f64 {
        self.x
    }

    pub fn y(self) -> f64 {
        self.y
    }

    /// The pixel (u, v) = ((W - 1) x, (H - 1) y) of an image of `width` x `height`.
    ///
    /// ```
    /// use pvla_geometry::NormalizedPoint;
    /// let p = NormalizedPoint::new(1.0, 0.5).unwrap().to_pixel(640, 480).unwrap();
    /// assert_eq!((p.u(), p.v()), (639.0, 239.5));
    /// ```
    pub fn to_pixel(self, width: u32, height: u32) -> Result<PixelPoint> {
        check_size("image", width, height, 1)?;
        Ok(PixelPoint {
            u: f64::from(width - 1) * self.x,
            v: f64::from(height - 1) * self.y,
        })
    }
}

impl TryFrom<[f64; 2]> for NormalizedPoint {
    type Error = GeometryError;

    fn try_from([x, y]: [f64; 2]) -> Result<Self> {
        Self::new(x, y)
    }
}

impl From<NormalizedPoint> for [f64; 2] {
    fn from(p: NormalizedPoint) -> Self {
        [p.x, p.y]
    }
}

/// A continuous pixel position (u right, v down, integer values at pixel
/// centres). It may lie outside the image: a projection can land anywhere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "[f64; 2]", into = "[f64; 2]")]
pub struct PixelPoint {
    u: f64,
    v: f64,
}

impl PixelPoint {
    /// A pixel position; both coordinates must be finite.
    pub fn new(u: f64, v: f64) -> Result<Self> {
        for (axis, value) in [('u', u), ('v', v)] {
            if !value.is_finite() {
                return Err(GeometryError::PixelNotFinite { axis, value });
            }
        }
        Ok(Self { u, v })
    }

    pub fn u(self) -> f64 {
        self.u
    }

    pub fn v(self) -> f64 {
        self.v
    }

    /// The normalized point (u / (W - 1), v / (H - 1)); both sides must be at
    /// least 2 and the pixel inside the image (between the corner centres).
    ///
    /// ```
    /// use pvla_geometry::PixelPoint;
    /// let p = PixelPoint::new(639.0, 0.0).unwrap().to_normalized(640, 480).unwrap();
    /// assert_eq!((p.x(), p.y()), (1.0, 0.0));
    /// ```
    pub fn to_normalized(self, width: u32, height: u32) -> Result<NormalizedPoint> {
        check_size("image", width, height, 2)?;
        NormalizedPoint::new(
            self.u / f64::from(width - 1),
            self.v / f64::from(height - 1),
        )
    }

    /// The pixel whose centre is nearest: each coordinate rounded half away
    /// from zero (u = 2.5 -> column 3). Errors when that pixel is outside
    /// the `width` x `height` image.
    ///
    /// ```
    /// use pvla_geometry::PixelPoint;
    /// let p = PixelPoint::new(2.5, 3.49).unwrap();
    /// assert_eq!(p.nearest_pixel(640, 480).unwrap(), (3, 3));
    /// ```
    pub fn nearest_pixel(self, width: u32, height: u32) -> Result<(u32, u32)> {
        let (col, row) = (self.u.round(), self.v.round());
        if col < 0.0 || row < 0.0 || col >= f64::from(width) || row >= f64::from(height) {
            return Err(GeometryError::PixelOutsideImage {
                col: col as i64,
                row: row as i64,
                width,
                height,
            });
        }
        Ok((col as u32, row as u32))
    }
}

impl TryFrom<[f64; 2]> for PixelPoint {
    type Error = GeometryError;

    fn try_from([u, v]: [f64; 2]) -> Result<Self> {
        Self::new(u, v)
    }
}

impl From<PixelPoint> for [f64; 2] {
    fn from(p: PixelPoint) -> Self {
        [p.u, p.v]
    }
}

/// The arg-max cell (i*, j*) of a heatmap of logits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeatmapPeak {
    /// i*: the row of the peak.
    pub row: u32,
    /// j*: the column of the peak.
    pub col: u32,
    /// The logit at the peak.
    pub logit: f32,
    /// W_o: the heatmap's width.
    pub width: u32,
    /// H_o: the heatmap's height.
    pub height: u32,
}

impl HeatmapPeak {
    /// The peak of a row-major `width` x `height` heatmap.
    ///
    /// Ties are broken deterministically: the *first* maximal cell in
    /// row-major order wins (smallest row, then smallest column). A NaN
    /// anywhere is an error naming its cell; infinities are ordinary values.
    ///
    /// ```
    /// use pvla_geometry::HeatmapPeak;
    /// // 3 wide, 2 high; the maximum 5.0 appears twice, the first one wins.
    /// let peak = HeatmapPeak::find(&[0.0, 5.0, 1.0, 5.0, 2.0, 3.0], 3, 2).unwrap();
    /// assert_eq!((peak.row, peak.col), (0, 1));
    /// let p = peak.normalized().unwrap();
    /// assert_eq!((p.x(), p.y()), (0.5, 0.0));
    /// ```
    pub fn find(logits: &[f32], width: u32, height: u32) -> Result<Self> {
        check_size("heatmap", width, height, 1)?;
        let expected = width as usize * height as usize;
        if logits.len() != expected {
            return Err(GeometryError::HeatmapShape {
                width,
                height,
                expected,
                actual: logits.len(),
            });
        }
        let mut best = 0usize;
        for (index, &logit) in logits.iter().enumerate() {
            if logit.is_nan() {
                return Err(GeometryError::HeatmapNan {
                    row: (index / width as usize) as u32,
                    col: (index % width as usize) as u32,
                });
            }
            // Strictly greater: an equal later cell never replaces the first.
            if logit > logits[best] {
                best = index;
            }
        }
        Ok(Self {
            row: (best / width as usize) as u32,
            col: (best % width as usize) as u32,
            logit: logits[best],
            width,
            height,
        })
    }

    /// The paper's normalized peak (j* / (W_o - 1), i* / (H_o - 1)).
    /// A heatmap with a side of 1 has no such position: an error.
    pub fn normalized(&self) -> Result<NormalizedPoint> {
        check_size("heatmap", self.width, self.height, 2)?;
        NormalizedPoint::new(
            f64::from(self.col) / f64::from(self.width - 1),
            f64::from(self.row) / f64::from(self.height - 1),
        )
    }
}

pub(crate) fn check_size(what: &'static str, width: u32, height: u32, min: u32) -> Result<()> {
    if width < min || height < min {
        return Err(GeometryError::ImageTooSmall {
            what,
            width,
            height,
            min,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalized_rejects_out_of_range_and_nan() {
        assert_eq!(
            NormalizedPoint::new(-0.1, 0.5),
            Err(GeometryError::NormalizedOutOfRange {
                axis: 'x',
                value: -0.1
            })
        );
        assert!(matches!(
            NormalizedPoint::new(0.5, f64::NAN),
            Err(GeometryError::NormalizedOutOfRange { axis: 'y', .. })
        ));
    }

    #[test]
    fn size_one_maps_to_zero_and_cannot_be_inverted() {
        let p = NormalizedPoint::new(0.7, 0.3).unwrap();
        let px = p.to_pixel(1, 5).unwrap();
        assert_eq!((px.u(), px.v()), (0.0, 4.0 * 0.3));
        assert!(matches!(
            px.to_normalized(1, 5),
            Err(GeometryError::ImageTooSmall { min: 2, .. })
        ));
        assert!(matches!(
            p.to_pixel(0, 5),
            Err(GeometryError::ImageTooSmall { width: 0, .. })
        ));
    }

    #[test]
    fn pixel_rejects_non_finite() {
        assert!(matches!(
            PixelPoint::new(f64::INFINITY, 0.0),
            Err(GeometryError::PixelNotFinite { axis: 'u', .. })
        ));
    }

    #[test]
    fn nearest_pixel_rounds_half_away_and_checks_bounds() {
        assert_eq!(
            PixelPoint::new(0.5, 1.4999).unwrap().nearest_pixel(4, 4),
            Ok((1, 1))
        );
        assert_eq!(
            PixelPoint::new(3.6, 0.0).unwrap().nearest_pixel(4, 4),
            Err(GeometryError::PixelOutsideImage {
                col: 4,
                row: 0,
                width: 4,
                height: 4
            })
        );
        assert!(
            PixelPoint::new(-0.6, 0.0)
                .unwrap()
                .nearest_pixel(4, 4)
                .is_err()
        );
    }

    #[test]
    fn heatmap_peak_errors() {
        assert_eq!(
            HeatmapPeak::find(&[0.0, f32::NAN, 1.0, 2.0], 2, 2),
            Err(GeometryError::HeatmapNan { row: 0, col: 1 })
        );
        assert_eq!(
            HeatmapPeak::find(&[0.0; 5], 2, 2),
            Err(GeometryError::HeatmapShape {
                width: 2,
                height: 2,
                expected: 4,
                actual: 5
            })
        );
        assert!(HeatmapPeak::find(&[], 0, 0).is_err());
        let single_column = HeatmapPeak::find(&[0.0, 1.0], 1, 2).unwrap();
        assert_eq!((single_column.row, single_column.col), (1, 0));
        assert!(single_column.normalized().is_err());
    }

    #[test]
    fn heatmap_peak_corner_and_ties() {
        let mut logits = vec![-1.0f32; 12];
        logits[11] = 3.0;
        let peak = HeatmapPeak::find(&logits, 4, 3).unwrap();
        let p = peak.normalized().unwrap();
        assert_eq!((p.x(), p.y()), (1.0, 1.0));
        let all_equal = HeatmapPeak::find(&[2.0; 12], 4, 3).unwrap();
        assert_eq!((all_equal.row, all_equal.col), (0, 0));
        let with_inf = HeatmapPeak::find(&[f32::NEG_INFINITY, f32::INFINITY], 2, 1).unwrap();
        assert_eq!(with_inf.col, 1);
    }
}
