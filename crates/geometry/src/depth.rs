//! Depth images and how a depth is read at a target pixel.
//!
//! A [`DepthView`] borrows a row-major depth buffer, either in metres (f32)
//! or in integer units with a scale (u16 millimetres from a PNG, say). It
//! never copies. A reading is *valid* when it is finite, positive and inside
//! the configured [`DepthRange`]; anything else is an error naming the pixel
//! and the reason, unless the [`DepthLookup`] allows the window fallback.

use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, InvalidDepthReason, Result};

/// The storage behind a depth view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum DepthData<'a> {
    Metres(&'a [f32]),
    Scaled {
        values: &'a [u16],
        metres_per_unit: f64,
    },
}

/// A borrowed row-major depth image (z-depth along the optical axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthView<'a> {
    width: u32,
    height: u32,
    data: DepthData<'a>,
}

impl<'a> DepthView<'a> {
    /// A view over depths in metres; `values.len()` must be `width * height`.
    ///
    /// ```
    /// use pvla_geometry::DepthView;
    /// let depth = [1.0f32; 6];
    /// let view = DepthView::metres(3, 2, &depth).unwrap();
    /// assert_eq!(view.raw_metres(2, 1).unwrap(), 1.0);
    /// assert!(view.raw_metres(3, 0).is_err());
    /// assert!(DepthView::metres(4, 2, &depth).is_err());
    /// ```
    pub fn metres(width: u32, height: u32, values: &'a [f32]) -> Result<Self> {
        check_len(width, height, values.len())?;
        Ok(Self {
            width,
            height,
            data: DepthData::Metres(values),
        })
    }

    /// A view over 16-bit depths in millimetres (0 = no reading), the
    /// format of the generated dataset's depth PNGs.
    pub fn millimetres(width: u32, height: u32, values: &'a [u16]) -> Result<Self> {
        Self::scaled(width, height, values, 1e-3)
    }

    /// A view over 16-bit depths of `metres_per_unit` each (positive, finite).
    pub fn scaled(
        width: u32,
        height: u32,
        values: &'a [u16],
        metres_per_unit: f64,
    ) -> Result<Self> {
        check_len(width, height, values.len())?;
        if !metres_per_unit.is_finite() || metres_per_unit <= 0.0 {
            return Err(GeometryError::InvalidDepthScale { metres_per_unit });
        }
        Ok(Self {
            width,
            height,
            data: DepthData::Scaled {
                values,
                metres_per_unit,
            },
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The reading at (`col`, `row`) in metres, unchecked for validity
    /// (0 or NaN pass through); a pixel outside the image is an error.
    pub fn raw_metres(&self, col: u32, row: u32) -> Result<f64> {
        if col >= self.width || row >= self.height {
            return Err(GeometryError::PixelOutsideImage {
                col: i64::from(col),
                row: i64::from(row),
                width: self.width,
                height: self.height,
            });
        }
        Ok(self.at(col, row))
    }

    /// The reading at a pixel the caller has checked is inside the image.
    fn at(&self, col: u32, row: u32) -> f64 {
        let index = row as usize * self.width as usize + col as usize;
        match self.data {
            DepthData::Metres(values) => f64::from(values[index]),
            DepthData::Scaled {
                values,
                metres_per_unit,
            } => f64::from(values[index]) * metres_per_unit,
        }
    }

    /// The borrowed buffer, for the batch lift's inner loop.
    pub(crate) fn data(&self) -> DepthData<'a> {
        self.data
    }

    /// The depth at (`col`, `row`) under `policy`, with how it was obtained.
    ///
    /// ```
    /// use pvla_geometry::{DepthLookup, DepthPolicy, DepthRange, DepthView};
    /// // 3x3 with a hole in the middle.
    /// let depth = [1.0f32, 1.0, 2.0, 1.0, 0.0, 2.0, 2.0, 2.0, 2.0];
    /// let view = DepthView::metres(3, 3, &depth).unwrap();
    /// let exact = DepthPolicy::new(DepthLookup::Exact, DepthRange::new(0.1, 5.0).unwrap());
    /// assert!(view.lookup(1, 1, &exact).is_err());
    /// let fallback = DepthPolicy::new(
    ///     DepthLookup::exact_or_window_median(3).unwrap(),
    ///     DepthRange::new(0.1, 5.0).unwrap(),
    /// );
    /// let sample = view.lookup(1, 1, &fallback).unwrap();
    /// assert_eq!(sample.depth_m, 2.0);
    /// assert_eq!(sample.valid_in_window, 8);
    /// ```
    pub fn lookup(&self, col: u32, row: u32, policy: &DepthPolicy) -> Result<DepthSample> {
        let centre = policy.range.check(self.raw_metres(col, row)?);
        match (policy.lookup, centre) {
            (DepthLookup::Exact | DepthLookup::ExactOrWindowMedian { .. }, Ok(depth_m)) => {
                Ok(DepthSample {
                    depth_m,
                    source: DepthSource::Exact,
                    valid_in_window: 1,
                })
            }
            (DepthLookup::Exact, Err(reason)) => {
                Err(GeometryError::InvalidDepth { col, row, reason })
            }
            (
                DepthLookup::WindowMedian { size } | DepthLookup::ExactOrWindowMedian { size },
                centre,
            ) => {
                let median = self.window_median(col, row, size, &policy.range);
                match (median, centre) {
                    (Some((depth_m, count)), _) => Ok(DepthSample {
                        depth_m,
                        source: DepthSource::WindowMedian { size },
                        valid_in_window: count,
                    }),
                    (None, Err(reason)) => Err(GeometryError::NoValidDepthInWindow {
                        col,
                        row,
                        size,
                        reason,
                    }),
                    // A valid centre is itself in the window, so the median exists.
                    (None, Ok(_)) => unreachable!("a valid centre depth is inside its own window"),
                }
            }
        }
    }

    /// Median of the valid depths in the `size` x `size` window centred on
    /// (col, row), clipped to the image; `None` when none is valid. With an
    /// even count the median is the mean of the two middle values.
    fn window_median(
        &self,
        col: u32,
        row: u32,
        size: u32,
        range: &DepthRange,
    ) -> Option<(f64, u32)> {
        let half = size / 2;
        let (c0, c1) = (col.saturating_sub(half), (col + half).min(self.width - 1));
        let (r0, r1) = (row.saturating_sub(half), (row + half).min(self.height - 1));
        let mut valid = Vec::with_capacity(((c1 - c0 + 1) * (r1 - r0 + 1)) as usize);
        for r in r0..=r1 {
            for c in c0..=c1 {
                if let Ok(d) = range.check(self.at(c, r)) {
                    valid.push(d);
                }
            }
        }
        if valid.is_empty() {
            return None;
        }
        // Every value passed the range check, so none is NaN.
        valid.sort_by(f64::total_cmp);
        let n = valid.len();
        let median = if n % 2 == 1 {
            valid[n / 2]
        } else {
            (valid[n / 2 - 1] + valid[n / 2]) / 2.0
        };
        Some((median, n as u32))
    }
}

fn check_len(width: u32, height: u32, actual: usize) -> Result<()> {
    let expected = width as usize * height as usize;
    if width == 0 || height == 0 {
        return Err(GeometryError::ImageTooSmall {
            what: "depth image",
            width,
            height,
            min: 1,
        });
    }
    if actual != expected {
        return Err(GeometryError::DepthShape {
            width,
            height,
            expected,
            actual,
        });
    }
    Ok(())
}

/// The depths a sensor is trusted for, metres, inclusive at both ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "DepthRangeRecord", into = "DepthRangeRecord")]
pub struct DepthRange {
    min_m: f64,
    max_m: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DepthRangeRecord {
    min_m: f64,
    max_m: f64,
}

impl TryFrom<DepthRangeRecord> for DepthRange {
    type Error = GeometryError;

    fn try_from(r: DepthRangeRecord) -> Result<Self> {
        DepthRange::new(r.min_m, r.max_m)
    }
}

impl From<DepthRange> for DepthRangeRecord {
    fn from(r: DepthRange) -> Self {
        Self {
            min_m: r.min_m,
            max_m: r.max_m,
        }
    }
}

impl DepthRange {
    /// `[min_m, max_m]` with 0 <= min < max; `min` finite, `max` may be
    /// +infinity (no upper bound). A depth of 0 is never valid whatever the
    /// range says: it is the sensor's "no reading".
    pub fn new(min_m: f64, max_m: f64) -> Result<Self> {
        let reason = if min_m.is_nan() || max_m.is_nan() {
            Some("bounds must not be NaN")
        } else if !min_m.is_finite() || min_m < 0.0 {
            Some("min must be finite and non-negative")
        } else if max_m <= min_m {
            Some("max must be greater than min")
        } else {
            None
        };
        match reason {
            Some(reason) => Err(GeometryError::InvalidDepthRange {
                min_m,
                max_m,
                reason,
            }),
            None => Ok(Self { min_m, max_m }),
        }
    }

    pub fn min_m(&self) -> f64 {
        self.min_m
    }

    pub fn max_m(&self) -> f64 {
        self.max_m
    }

    /// The depth if valid, otherwise why not.
    pub fn check(&self, depth_m: f64) -> Result<f64, InvalidDepthReason> {
        if !depth_m.is_finite() {
            Err(InvalidDepthReason::NotFinite(depth_m))
        } else if depth_m == 0.0 {
            Err(InvalidDepthReason::Zero)
        } else if depth_m < 0.0 {
            Err(InvalidDepthReason::Negative(depth_m))
        } else if depth_m < self.min_m {
            Err(InvalidDepthReason::BelowMin {
                depth_m,
                min_m: self.min_m,
            })
        } else if depth_m > self.max_m {
            Err(InvalidDepthReason::AboveMax {
                depth_m,
                max_m: self.max_m,
            })
        } else {
            Ok(depth_m)
        }
    }
}

/// How a depth is read at the target pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "DepthLookupRecord", into = "DepthLookupRecord")]
pub enum DepthLookup {
    /// The pixel's own reading; invalid is an error.
    Exact,
    /// Always the median of the valid readings in a `size` x `size` window
    /// (odd size) centred on the pixel, clipped at the image border.
    WindowMedian { size: u32 },
    /// The pixel's own reading when valid, else the window median.
    ExactOrWindowMedian { size: u32 },
}

/// Serialized form: `{"mode": "exact"}`, `{"mode": "window_median", "window": 5}`,
/// `{"mode": "exact_or_window_median", "window": 5}`.
#[derive(Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
enum DepthLookupRecord {
    Exact,
    WindowMedian { window: u32 },
    ExactOrWindowMedian { window: u32 },
}

impl TryFrom<DepthLookupRecord> for DepthLookup {
    type Error = GeometryError;

    fn try_from(r: DepthLookupRecord) -> Result<Self> {
        match r {
            DepthLookupRecord::Exact => Ok(Self::Exact),
            DepthLookupRecord::WindowMedian { window } => Self::window_median(window),
            DepthLookupRecord::ExactOrWindowMedian { window } => {
                Self::exact_or_window_median(window)
            }
        }
    }
}

impl From<DepthLookup> for DepthLookupRecord {
    fn from(l: DepthLookup) -> Self {
        match l {
            DepthLookup::Exact => Self::Exact,
            DepthLookup::WindowMedian { size } => Self::WindowMedian { window: size },
            DepthLookup::ExactOrWindowMedian { size } => Self::ExactOrWindowMedian { window: size },
        }
    }
}

impl DepthLookup {
    /// [`DepthLookup::WindowMedian`] with a checked odd `size`.
    pub fn window_median(size: u32) -> Result<Self> {
        check_window(size)?;
        Ok(Self::WindowMedian { size })
    }

    /// [`DepthLookup::ExactOrWindowMedian`] with a checked odd `size`.
    pub fn exact_or_window_median(size: u32) -> Result<Self> {
        check_window(size)?;
        Ok(Self::ExactOrWindowMedian { size })
    }

    /// Re-checks a value built directly from the enum variants.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Self::Exact => Ok(()),
            Self::WindowMedian { size } | Self::ExactOrWindowMedian { size } => check_window(size),
        }
    }
}

fn check_window(size: u32) -> Result<()> {
    if size % 2 == 1 {
        Ok(())
    } else {
        Err(GeometryError::InvalidWindowSize { size })
    }
}

/// A lookup mode together with the valid depth range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthPolicy {
    pub lookup: DepthLookup,
    pub range: DepthRange,
}

impl DepthPolicy {
    pub fn new(lookup: DepthLookup, range: DepthRange) -> Self {
        Self { lookup, range }
    }
}

/// Where a looked-up depth came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthSource {
    Exact,
    WindowMedian { size: u32 },
}

/// A depth read under a [`DepthPolicy`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    pub depth_m: f64,
    pub source: DepthSource,
    /// How many valid readings the median was taken over (1 for exact).
    pub valid_in_window: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn range() -> DepthRange {
        DepthRange::new(0.2, 3.0).unwrap()
    }

    #[test]
    fn shape_and_scale_errors() {
        assert_eq!(
            DepthView::metres(3, 2, &[1.0; 5]),
            Err(GeometryError::DepthShape {
                width: 3,
                height: 2,
                expected: 6,
                actual: 5
            })
        );
        assert!(matches!(
            DepthView::metres(0, 2, &[]),
            Err(GeometryError::ImageTooSmall { width: 0, .. })
        ));
        for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                DepthView::scaled(1, 1, &[1], bad),
                Err(GeometryError::InvalidDepthScale { .. })
            ));
        }
    }

    #[test]
    fn range_errors() {
        for (min, max) in [
            (-0.1, 1.0),
            (1.0, 1.0),
            (2.0, 1.0),
            (f64::NAN, 1.0),
            (f64::INFINITY, f64::INFINITY),
        ] {
            assert!(
                matches!(
                    DepthRange::new(min, max),
                    Err(GeometryError::InvalidDepthRange { .. })
                ),
                "[{min}, {max}] accepted"
            );
        }
        assert!(DepthRange::new(0.0, f64::INFINITY).is_ok());
    }

    #[test]
    fn window_size_must_be_odd() {
        assert_eq!(
            DepthLookup::window_median(4),
            Err(GeometryError::InvalidWindowSize { size: 4 })
        );
        assert!(DepthLookup::exact_or_window_median(0).is_err());
        assert!(DepthLookup::WindowMedian { size: 2 }.validate().is_err());
        assert!(DepthLookup::window_median(1).is_ok());
    }

    #[test]
    fn exact_reports_pixel_and_each_reason() {
        let depth = [0.0f32, f32::NAN, 0.1, 4.0, -1.0, f32::INFINITY];
        let view = DepthView::metres(3, 2, &depth).unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, range());
        let reasons: Vec<String> = (0..6)
            .map(|i| view.lookup(i % 3, i / 3, &policy).unwrap_err().to_string())
            .collect();
        assert!(reasons[0].contains("(col 0, row 0)") && reasons[0].contains("is 0"));
        assert!(reasons[1].contains("(col 1, row 0)") && reasons[1].contains("not finite (NaN)"));
        assert!(
            reasons[2].contains("below the minimum 0.2"),
            "{}",
            reasons[2]
        );
        assert!(
            reasons[3].contains("(col 0, row 1)") && reasons[3].contains("above the maximum 3")
        );
        assert!(reasons[4].contains("negative"));
        assert!(reasons[5].contains("inf"));
    }

    #[test]
    fn outside_pixel_is_an_error() {
        let view = DepthView::metres(2, 2, &[1.0; 4]).unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, range());
        assert!(matches!(
            view.lookup(2, 0, &policy),
            Err(GeometryError::PixelOutsideImage { col: 2, .. })
        ));
    }

    #[test]
    fn millimetres_are_scaled() {
        let view = DepthView::millimetres(2, 1, &[0, 1500]).unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, range());
        assert_eq!(view.lookup(1, 0, &policy).unwrap().depth_m, 1.5);
        assert!(matches!(
            view.lookup(0, 0, &policy),
            Err(GeometryError::InvalidDepth {
                reason: InvalidDepthReason::Zero,
                ..
            })
        ));
    }

    #[test]
    fn window_median_even_count_and_border_clipping() {
        // Corner pixel invalid; its clipped 3x3 window holds 3 valid values.
        let depth = [0.0f32, 1.0, 9.0, 2.0, 3.0, 9.0];
        let view = DepthView::metres(3, 2, &depth).unwrap();
        let policy = DepthPolicy::new(DepthLookup::exact_or_window_median(3).unwrap(), range());
        let s = view.lookup(0, 0, &policy).unwrap();
        assert_eq!((s.depth_m, s.valid_in_window), (2.0, 3));
        assert_eq!(s.source, DepthSource::WindowMedian { size: 3 });
        // Always-median on a valid pixel still takes the median; the window
        // of (2, 0) holds 1, 9, 3, 9: an even count, so the two middle values
        // are averaged.
        let wide = DepthRange::new(0.2, 10.0).unwrap();
        let always = DepthPolicy::new(DepthLookup::window_median(3).unwrap(), wide);
        let s = view.lookup(2, 0, &always).unwrap();
        assert_eq!((s.depth_m, s.valid_in_window), (6.0, 4));
        // With max 3 m the 9s drop out: median of 1 and 3.
        let always = DepthPolicy::new(DepthLookup::window_median(3).unwrap(), range());
        let s = view.lookup(2, 0, &always).unwrap();
        assert_eq!((s.depth_m, s.valid_in_window), (2.0, 2));
        // Exact-first keeps a valid centre untouched.
        let s = view.lookup(1, 0, &policy).unwrap();
        assert_eq!((s.depth_m, s.source), (1.0, DepthSource::Exact));
    }

    #[test]
    fn empty_window_names_pixel_window_and_reason() {
        let view = DepthView::metres(3, 3, &[0.0; 9]).unwrap();
        let policy = DepthPolicy::new(DepthLookup::exact_or_window_median(5).unwrap(), range());
        let err = view.lookup(1, 2, &policy).unwrap_err();
        assert_eq!(
            err,
            GeometryError::NoValidDepthInWindow {
                col: 1,
                row: 2,
                size: 5,
                reason: InvalidDepthReason::Zero
            }
        );
        assert!(err.to_string().contains("5x5 window"));
    }

    #[test]
    fn lookup_serde_form() {
        let l: DepthLookup =
            serde_json::from_str(r#"{"mode":"exact_or_window_median","window":5}"#).unwrap();
        assert_eq!(l, DepthLookup::ExactOrWindowMedian { size: 5 });
        let err = serde_json::from_str::<DepthLookup>(r#"{"mode":"window_median","window":4}"#)
            .unwrap_err();
        assert!(err.to_string().contains("window size 4"), "{err}");
        assert!(serde_json::from_str::<DepthRange>(r#"{"min_m":1.0,"max_m":0.5}"#).is_err());
    }
}
