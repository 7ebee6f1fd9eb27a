//! Image preprocessing as Qwen2.5-VL's reference image processor does it.
//!
//! The slow (PIL) path of `Qwen2VLImageProcessor`, the default of
//! transformers 4.51 that Embodied-R1 pins: smart resize to multiples of
//! `patch_size * merge_size` within `[min_pixels, max_pixels]`, PIL's bicubic
//! resampling on 8-bit RGB (separable, fixed-point, horizontal pass first,
//! rounded to u8 between the passes), rescale by 1/255, CLIP mean/std
//! normalisation, and the patch flattening order the vision tower expects:
//! patches grouped by 2x2 merge block in row-major block order, each patch
//! `[channel, temporal, row, column]` with the still image repeated over the
//! temporal patch.

use std::path::Path;

use image::RgbImage;
use serde::Deserialize;

use crate::error::{BackboneError, Result};

/// OpenAI CLIP's per-channel mean, the Qwen2-VL default.
pub const CLIP_MEAN: [f64; 3] = [0.48145466, 0.4578275, 0.40821073];
/// OpenAI CLIP's per-channel standard deviation, the Qwen2-VL default.
pub const CLIP_STD: [f64; 3] = [0.26862954, 0.26130258, 0.27577711];
/// PIL's `Image.BICUBIC`, the only resampling filter implemented.
const PIL_BICUBIC: u64 = 3;

/// The image processor's settings (`preprocessor_config.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct PreprocessorConfig {
    /// Fewest pixels after resizing.
    pub min_pixels: u64,
    /// Most pixels after resizing.
    pub max_pixels: u64,
    /// Spatial patch side (14).
    pub patch_size: u32,
    /// Frames per temporal patch (2).
    pub temporal_patch_size: u32,
    /// Patches merged per side (2).
    pub merge_size: u32,
    /// Per-channel mean subtracted after rescaling.
    pub image_mean: [f64; 3],
    /// Per-channel standard deviation divided by.
    pub image_std: [f64; 3],
}

impl Default for PreprocessorConfig {
    /// Qwen2.5-VL's published processor settings.
    fn default() -> Self {
        Self {
            min_pixels: 56 * 56,
            max_pixels: 28 * 28 * 1280,
            patch_size: 14,
            temporal_patch_size: 2,
            merge_size: 2,
            image_mean: CLIP_MEAN,
            image_std: CLIP_STD,
        }
    }
}

/// The subset of `preprocessor_config.json` that matters, with the switches checked.
#[derive(Debug, Deserialize)]
struct RawPreprocessor {
    min_pixels: Option<u64>,
    max_pixels: Option<u64>,
    size: Option<RawSize>,
    patch_size: Option<u32>,
    temporal_patch_size: Option<u32>,
    merge_size: Option<u32>,
    image_mean: Option<[f64; 3]>,
    image_std: Option<[f64; 3]>,
    resample: Option<u64>,
    do_resize: Option<bool>,
    do_rescale: Option<bool>,
    rescale_factor: Option<f64>,
    do_normalize: Option<bool>,
}

#[derive(Debug, Deserialize)]
struct RawSize {
    shortest_edge: Option<u64>,
    longest_edge: Option<u64>,
    min_pixels: Option<u64>,
    max_pixels: Option<u64>,
}

impl PreprocessorConfig {
    /// Reads `preprocessor_config.json`; fields it lacks keep Qwen's defaults.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| BackboneError::io(path.to_path_buf(), e))?;
        let raw: RawPreprocessor =
            serde_json::from_str(&text).map_err(|e| BackboneError::Format {
                path: path.to_path_buf(),
                message: format!("not a valid image processor configuration: {e}"),
            })?;
        let unsupported = |field: &str, value: String, why: &str| BackboneError::Format {
            path: path.to_path_buf(),
            message: format!("field `{field}` = {value} is not supported: {why}"),
        };
        if let Some(r) = raw.resample
            && r != PIL_BICUBIC
        {
            return Err(unsupported(
                "resample",
                r.to_string(),
                "only PIL bicubic (3) is implemented",
            ));
        }
        for (field, value) in [
            ("do_resize", raw.do_resize),
            ("do_rescale", raw.do_rescale),
            ("do_normalize", raw.do_normalize),
        ] {
            if value == Some(false) {
                return Err(unsupported(
                    field,
                    "false".into(),
                    "the vision tower expects resized, rescaled and normalised input",
                ));
            }
        }
        if let Some(f) = raw.rescale_factor
            && (f - 1.0 / 255.0).abs() > 1e-12
        {
            return Err(unsupported(
                "rescale_factor",
                f.to_string(),
                "only 1/255 is implemented",
            ));
        }
        let d = Self::default();
        let size = raw.size.as_ref();
        let cfg = Self {
            min_pixels: raw
                .min_pixels
                .or(size.and_then(|s| s.min_pixels.or(s.shortest_edge)))
                .unwrap_or(d.min_pixels),
            max_pixels: raw
                .max_pixels
                .or(size.and_then(|s| s.max_pixels.or(s.longest_edge)))
                .unwrap_or(d.max_pixels),
            patch_size: raw.patch_size.unwrap_or(d.patch_size),
            temporal_patch_size: raw.temporal_patch_size.unwrap_or(d.temporal_patch_size),
            merge_size: raw.merge_size.unwrap_or(d.merge_size),
            image_mean: raw.image_mean.unwrap_or(d.image_mean),
            image_std: raw.image_std.unwrap_or(d.image_std),
        };
        cfg.validate().map_err(|m| BackboneError::Format {
            path: path.to_path_buf(),
            message: m,
        })?;
        Ok(cfg)
    }

    /// Rejects zero patch sizes, `min_pixels > max_pixels` and a zero or non-finite std.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.patch_size == 0 || self.merge_size == 0 || self.temporal_patch_size == 0 {
            return Err(format!(
                "patch_size {}, merge_size {} and temporal_patch_size {} must be positive",
                self.patch_size, self.merge_size, self.temporal_patch_size
            ));
        }
        if self.min_pixels > self.max_pixels {
            return Err(format!(
                "min_pixels = {} exceeds max_pixels = {}",
                self.min_pixels, self.max_pixels
            ));
        }
        if let Some(s) = self.image_std.iter().find(|s| **s == 0.0 || !s.is_finite()) {
            return Err(format!("image_std contains {s}"));
        }
        Ok(())
    }

    /// The side every resized dimension is a multiple of (28).
    pub fn factor(&self) -> u32 {
        self.patch_size * self.merge_size
    }
}

/// The resized (height, width): multiples of `factor`, aspect ratio kept as
/// closely as possible, pixel count within `[min_pixels, max_pixels]`.
pub fn smart_resize(
    height: u32,
    width: u32,
    factor: u32,
    min_pixels: u64,
    max_pixels: u64,
) -> Result<(u32, u32)> {
    if height == 0 || width == 0 {
        return Err(BackboneError::Shape {
            what: "image".into(),
            got: vec![height as usize, width as usize],
            expected: "a non-empty image".into(),
        });
    }
    let (h, w, f) = (f64::from(height), f64::from(width), f64::from(factor));
    if h.max(w) / h.min(w) > 200.0 {
        return Err(BackboneError::Shape {
            what: "image aspect ratio".into(),
            got: vec![height as usize, width as usize],
            expected: "at most 200:1".into(),
        });
    }
    // Python's round() rounds halves to even.
    let mut h_bar = (h / f).round_ties_even() * f;
    let mut w_bar = (w / f).round_ties_even() * f;
    if h_bar * w_bar > max_pixels as f64 {
        let beta = (h * w / max_pixels as f64).sqrt();
        h_bar = f.max((h / beta / f).floor() * f);
        w_bar = f.max((w / beta / f).floor() * f);
    } else if h_bar * w_bar < min_pixels as f64 {
        let beta = (min_pixels as f64 / (h * w)).sqrt();
        h_bar = (h * beta / f).ceil() * f;
        w_bar = (w * beta / f).ceil() * f;
    }
    Ok((h_bar as u32, w_bar as u32))
}

/// Fixed-point bits of PIL's 8-bit resampling coefficients.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// PIL's bicubic kernel (a = -0.5), support 2.
fn bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// For each output index: the first input index and the fixed-point weights.
fn coefficients(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            // PIL truncates toward zero, then clamps.
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let w: Vec<f64> = (xmin..xmax)
                .map(|x| bicubic((x as f64 - center + 0.5) * ss))
                .collect();
            let total: f64 = w.iter().sum();
            let fixed = w
                .iter()
                .map(|&k| {
                    let k = if total != 0.0 { k / total } else { k };
                    let v = k * f64::from(1u32 << PRECISION_BITS);
                    (if k < 0.0 { v - 0.5 } else { v + 0.5 }) as i32
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes 8-bit RGB to `width` x `height` exactly as PIL's `Image.resize(..., BICUBIC)`.
pub fn resize_bicubic(image: &RgbImage, width: u32, height: u32) -> RgbImage {
    let (w0, h0) = (image.width() as usize, image.height() as usize);
    let (w1, h1) = (width as usize, height as usize);
    if (w0, h0) == (w1, h1) {
        return image.clone();
    }
    let src = image.as_raw();
    let round = 1i64 << (PRECISION_BITS - 1);
    // Horizontal pass (skipped when the width is unchanged), rounded to u8.
    let horizontal: Vec<u8> = if w1 != w0 {
        let cx = coefficients(w0, w1);
        let mut out = vec![0u8; w1 * h0 * 3];
        for y in 0..h0 {
            for (x, (xmin, k)) in cx.iter().enumerate() {
                for c in 0..3 {
                    let mut acc = round;
                    for (i, &kk) in k.iter().enumerate() {
                        acc += i64::from(src[(y * w0 + xmin + i) * 3 + c]) * i64::from(kk);
                    }
                    out[(y * w1 + x) * 3 + c] = clip8(acc);
                }
            }
        }
        out
    } else {
        src.clone()
    };
    // Vertical pass.
    let data = if h1 != h0 {
        let cy = coefficients(h0, h1);
        let mut out = vec![0u8; w1 * h1 * 3];
        for (y, (ymin, k)) in cy.iter().enumerate() {
            for x in 0..w1 {
                for c in 0..3 {
                    let mut acc = round;
                    for (i, &kk) in k.iter().enumerate() {
                        acc += i64::from(horizontal[((ymin + i) * w1 + x) * 3 + c]) * i64::from(kk);
                    }
                    out[(y * w1 + x) * 3 + c] = clip8(acc);
                }
            }
        }
        out
    } else {
        horizontal
    };
    RgbImage::from_raw(width, height, data).expect("buffer sized for the output image")
}

/// The vision tower's input for one image.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelValues {
    /// `[patches, 3 * temporal * patch * patch]`, row-major.
    pub values: Vec<f32>,
    /// (t, h, w) in patches; t = 1 for a still image.
    pub grid_thw: [usize; 3],
    /// Values per patch.
    pub patch_dim: usize,
}

impl PixelValues {
    /// Number of patches.
    pub fn patches(&self) -> usize {
        self.grid_thw.iter().product()
    }
}

/// Resizes, normalises and patchifies one RGB image.
pub fn preprocess(image: &RgbImage, cfg: &PreprocessorConfig) -> Result<PixelValues> {
    let (rh, rw) = smart_resize(
        image.height(),
        image.width(),
        cfg.factor(),
        cfg.min_pixels,
        cfg.max_pixels,
    )?;
    let resized = resize_bicubic(image, rw, rh);
    let (h, w) = (rh as usize, rw as usize);
    // numpy: u8 -> f64 * (1/255) -> f32, then (x - mean) / std in f32.
    let scale = 1.0f64 / 255.0;
    let mean = cfg.image_mean.map(|m| m as f32);
    let std = cfg.image_std.map(|s| s as f32);
    let raw = resized.as_raw();
    let norm = |y: usize, x: usize, c: usize| -> f32 {
        let v = (f64::from(raw[(y * w + x) * 3 + c]) * scale) as f32;
        (v - mean[c]) / std[c]
    };
    let p = cfg.patch_size as usize;
    let m = cfg.merge_size as usize;
    let tp = cfg.temporal_patch_size as usize;
    let (gh, gw) = (h / p, w / p);
    let patch_dim = 3 * tp * p * p;
    let mut values = Vec::with_capacity(gh * gw * patch_dim);
    for bh in 0..gh / m {
        for bw in 0..gw / m {
            for mh in 0..m {
                for mw in 0..m {
                    let (py, px) = ((bh * m + mh) * p, (bw * m + mw) * p);
                    for c in 0..3 {
                        for _ in 0..tp {
                            for y in 0..p {
                                for x in 0..p {
                                    values.push(norm(py + y, px + x, c));
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(PixelValues {
        values,
        grid_thw: [1, gh, gw],
        patch_dim,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smart_resize_rounds_scales_up_and_scales_down() {
        // Plain rounding to multiples of 28 (ties to even as in Python).
        assert_eq!(
            smart_resize(480, 640, 28, 3136, 1 << 30).unwrap(),
            (476, 644)
        );
        assert_eq!(smart_resize(42, 70, 28, 0, 1 << 30).unwrap(), (56, 56));
        // Too few pixels: scaled up with ceil.
        assert_eq!(smart_resize(30, 40, 28, 3136, 50176).unwrap(), (56, 84));
        // Too many: scaled down with floor.
        assert_eq!(smart_resize(200, 300, 28, 3136, 50176).unwrap(), (168, 252));
        // Embodied-R1's evaluation sizing of a 640x480 camera image.
        assert_eq!(
            smart_resize(480, 640, 28, 256 * 28 * 28, 1605632).unwrap(),
            (476, 644)
        );
        let err = smart_resize(1, 300, 28, 0, 1 << 30)
            .unwrap_err()
            .to_string();
        assert!(err.contains("at most 200:1"), "{err}");
    }

    #[test]
    fn bicubic_keeps_a_constant_image_constant_and_a_ramp_monotonic() {
        let flat = RgbImage::from_pixel(7, 5, image::Rgb([10, 200, 77]));
        let up = resize_bicubic(&flat, 19, 11);
        assert!(up.pixels().all(|p| p.0 == [10, 200, 77]));
        let ramp = RgbImage::from_fn(40, 3, |x, _| image::Rgb([(x * 6) as u8, 0, 0]));
        for (w, h) in [(13, 3), (97, 5)] {
            let r = resize_bicubic(&ramp, w, h);
            let row: Vec<u8> = (0..w).map(|x| r.get_pixel(x, 1).0[0]).collect();
            assert!(row.windows(2).all(|p| p[0] <= p[1]), "{row:?}");
        }
    }
}
