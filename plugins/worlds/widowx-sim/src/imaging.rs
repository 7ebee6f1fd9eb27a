//! PNG output of rendered frames: RGB, 16-bit depth in millimetres, masks,
//! and a colour-mapped depth picture for people to look at.

use std::path::Path;

use pvla_interface::RgbImage;

use crate::SimError;
use crate::render::Frame;

fn save_error(path: &Path, e: image::ImageError) -> SimError {
    SimError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// 8-bit RGB of a frame.
pub fn save_rgb(frame: &Frame, path: &Path) -> Result<(), SimError> {
    save_rgb_image(&frame.rgb_image(), path)
}

/// 8-bit RGB.
pub fn save_rgb_image(rgb: &RgbImage, path: &Path) -> Result<(), SimError> {
    rgb.validate()
        .map_err(|e| SimError::InvalidArgument(format!("{}: {e}", path.display())))?;
    image::RgbImage::from_raw(rgb.width, rgb.height, rgb.data.clone())
        .expect("validated: the buffer is width * height * 3")
        .save(path)
        .map_err(|e| save_error(path, e))
}

/// Depth in millimetres as 16-bit grey, 0 where there is no reading (and
/// beyond 65.535 m, which the scene never reaches).
pub fn depth_millimetres(frame: &Frame) -> Vec<u16> {
    frame
        .depth
        .iter()
        .map(|&d| {
            if d > 0.0 && d.is_finite() {
                (d * 1000.0).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

pub fn save_depth_mm(frame: &Frame, path: &Path) -> Result<(), SimError> {
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        frame.width,
        frame.height,
        depth_millimetres(frame),
    )
    .expect("a frame's depth buffer is width * height")
    .save(path)
    .map_err(|e| save_error(path, e))
}

/// 8-bit mask, 255 inside.
pub fn save_mask(mask: &[bool], width: u32, height: u32, path: &Path) -> Result<(), SimError> {
    image::GrayImage::from_raw(
        width,
        height,
        mask.iter().map(|&m| if m { 255 } else { 0 }).collect(),
    )
    .ok_or_else(|| {
        SimError::InvalidArgument(format!(
            "mask of {} pixels is not {width}x{height}",
            mask.len()
        ))
    })?
    .save(path)
    .map_err(|e| save_error(path, e))
}

/// Depth as a colour map (near = warm, far = cool, no reading = black).
pub fn save_depth_visualisation(frame: &Frame, path: &Path) -> Result<(), SimError> {
    let valid: Vec<f32> = frame.depth.iter().copied().filter(|d| *d > 0.0).collect();
    let near = valid.iter().copied().fold(f32::INFINITY, f32::min);
    let far = valid.iter().copied().fold(0.0, f32::max);
    let span = (far - near).max(1e-6);
    let rgb = frame
        .depth
        .iter()
        .flat_map(|&d| {
            if d <= 0.0 {
                return [0, 0, 0];
            }
            let t = ((d - near) / span).clamp(0.0, 1.0);
            // A simple warm-to-cool ramp.
            let r = (255.0 * (1.0 - t)).round() as u8;
            let g = (255.0 * (1.0 - (2.0 * t - 1.0).abs())).round() as u8;
            let b = (255.0 * t).round() as u8;
            [r, g, b]
        })
        .collect();
    image::RgbImage::from_raw(frame.width, frame.height, rgb)
        .expect("one RGB triple per depth pixel")
        .save(path)
        .map_err(|e| save_error(path, e))
}
