//! Per-episode pictures: the observation with the OFG heatmap blended in,
//! each slot's point (pick green, place blue, others magenta) and a VTG trace
//! in yellow, drawn at the observation's resolution.

use std::path::Path;

use pvla_contracts::{Heatmap, RgbImage};

use crate::perception::Reading;
use crate::{Result, RunnerError};

const PICK: [u8; 3] = [40, 220, 60];
const PLACE: [u8; 3] = [40, 120, 255];
const OTHER: [u8; 3] = [230, 60, 220];
const TRACE: [u8; 3] = [255, 220, 40];

/// Draw the readings of one episode over `image`.
pub fn draw(image: &RgbImage, readings: &[(String, Reading)]) -> Result<RgbImage> {
    image.validate()?;
    let mut out = image.clone();
    for (_, r) in readings {
        if let Some(h) = &r.heatmap {
            blend_heatmap(&mut out, h);
        }
    }
    for (slot, r) in readings {
        if let Some(t) = &r.trajectory {
            let px: Vec<(f64, f64)> = t.iter().map(|p| to_pixel(&out, *p)).collect();
            for w in px.windows(2) {
                line(&mut out, w[0], w[1], TRACE);
            }
            for p in &px {
                disc(&mut out, *p, 3.0, TRACE);
            }
        }
        if let Some(p) = r.point {
            let colour = match slot.as_str() {
                "pick" => PICK,
                "place" => PLACE,
                _ => OTHER,
            };
            let at = to_pixel(&out, p);
            marker(&mut out, at, colour);
        }
    }
    Ok(out)
}

/// Write `image` as PNG.
pub fn save(image: &RgbImage, path: &Path) -> Result<()> {
    image::RgbImage::from_raw(image.width, image.height, image.data.clone())
        .ok_or_else(|| RunnerError::io(path, "image buffer does not match its size"))?
        .save(path)
        .map_err(|e| RunnerError::io(path, e))
}

fn to_pixel(image: &RgbImage, p: [f64; 2]) -> (f64, f64) {
    (
        p[0] * f64::from(image.width - 1),
        p[1] * f64::from(image.height - 1),
    )
}

fn put(image: &mut RgbImage, x: i64, y: i64, colour: [u8; 3], alpha: f64) {
    if x < 0 || y < 0 || x >= i64::from(image.width) || y >= i64::from(image.height) {
        return;
    }
    let i = ((y as usize) * image.width as usize + x as usize) * 3;
    for (value, &target) in image.data[i..i + 3].iter_mut().zip(&colour) {
        let old = f64::from(*value);
        *value = (old + (f64::from(target) - old) * alpha).round() as u8;
    }
}

/// Min-max normalised heatmap, bilinearly sampled at every pixel, blended
/// as a red-yellow ramp with opacity rising with the value.
fn blend_heatmap(image: &mut RgbImage, h: &Heatmap) {
    if h.width < 2 || h.height < 2 || h.data.len() != h.width * h.height {
        return;
    }
    let (lo, hi) = h
        .data
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let span = (hi - lo).max(1e-6);
    let at = |i: usize, j: usize| f64::from((h.data[i * h.width + j] - lo) / span);
    let (w, hh) = (image.width as usize, image.height as usize);
    for v in 0..hh {
        let fi = v as f64 * (h.height - 1) as f64 / (hh - 1).max(1) as f64;
        let (i0, ti) = (fi.floor() as usize, fi.fract());
        let i1 = (i0 + 1).min(h.height - 1);
        for u in 0..w {
            let fj = u as f64 * (h.width - 1) as f64 / (w - 1).max(1) as f64;
            let (j0, tj) = (fj.floor() as usize, fj.fract());
            let j1 = (j0 + 1).min(h.width - 1);
            let value = (at(i0, j0) * (1.0 - tj) + at(i0, j1) * tj) * (1.0 - ti)
                + (at(i1, j0) * (1.0 - tj) + at(i1, j1) * tj) * ti;
            let colour = [
                (255.0 * (2.0 * value).min(1.0)) as u8,
                (255.0 * (2.0 * value - 1.0).clamp(0.0, 1.0)) as u8,
                0,
            ];
            // The lower third stays clear so the scene remains visible.
            let alpha = 0.7 * ((value - 0.33) / 0.67).max(0.0);
            put(image, u as i64, v as i64, colour, alpha);
        }
    }
}

fn disc(image: &mut RgbImage, (cx, cy): (f64, f64), r: f64, colour: [u8; 3]) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if ((dx * dx + dy * dy) as f64) <= r * r {
                put(
                    image,
                    cx.round() as i64 + dx,
                    cy.round() as i64 + dy,
                    colour,
                    1.0,
                );
            }
        }
    }
}

fn line(image: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        disc(image, (x, y), 1.0, colour);
    }
}

/// A ring with a cross: visible on any background.
fn marker(image: &mut RgbImage, (cx, cy): (f64, f64), colour: [u8; 3]) {
    for k in 0..64 {
        let a = k as f64 / 64.0 * std::f64::consts::TAU;
        for r in [7.0, 8.0] {
            put(
                image,
                (cx + r * a.cos()).round() as i64,
                (cy + r * a.sin()).round() as i64,
                [0, 0, 0],
                1.0,
            );
        }
        put(
            image,
            (cx + 6.0 * a.cos()).round() as i64,
            (cy + 6.0 * a.sin()).round() as i64,
            colour,
            1.0,
        );
    }
    line(image, (cx - 11.0, cy), (cx + 11.0, cy), colour);
    line(image, (cx, cy - 11.0), (cx, cy + 11.0), colour);
}

#[cfg(test)]
mod tests {
    use super::*;
    use pvla_contracts::GeometryKind;

    #[test]
    fn points_and_heatmap_peaks_are_drawn_where_they_belong() {
        let image = RgbImage {
            width: 64,
            height: 48,
            data: vec![128; 64 * 48 * 3],
        };
        let mut data = vec![0.0; 16];
        data[3 * 4 + 3] = 5.0; // peak at the bottom-right cell
        let reading = Reading {
            head: "pick".into(),
            emitted: GeometryKind::Heatmap,
            point: Some([0.25, 0.5]),
            heatmap: Some(Heatmap {
                height: 4,
                width: 4,
                data,
            }),
            trajectory: None,
            text: None,
            failure: None,
            readout_s: 0.0,
        };
        let out = draw(&image, &[("pick".into(), reading)]).unwrap();
        let px = |x: usize, y: usize| &out.data[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3];
        // The pick marker's centre is green.
        let (cx, cy) = (
            (0.25f64 * 63.0).round() as usize,
            (0.5f64 * 47.0).round() as usize,
        );
        assert_eq!(px(cx, cy), PICK);
        // The heatmap's peak corner is tinted towards yellow; the far corner is untouched.
        assert!(
            px(63, 47)[0] > 200 && px(63, 47)[2] < 128,
            "{:?}",
            px(63, 47)
        );
        assert_eq!(px(0, 0), [128, 128, 128]);
    }
}
