//! The pictures a policy sees: openpi's resize with padding, and the
//! overlay guidance marks.

use image::{RgbImage as Picture, imageops};
use pvla_interface::RgbImage;

/// Resize to `width` x `height` keeping the aspect ratio, centred on black,
/// as `openpi_client.image_tools.resize_with_pad` does: the scale is the
/// larger of the two ratios, the resized sides are truncated to integers,
/// the pad offsets are `int((side - resized) / 2)`, and the interpolation
/// is bilinear (PIL's, here `image`'s triangle filter: the same weights up
/// to rounding). An image already of the size is returned as it is.
pub fn resize_with_pad(image: &RgbImage, width: u32, height: u32) -> RgbImage {
    if (image.width, image.height) == (width, height) {
        return image.clone();
    }
    let ratio = f64::max(
        f64::from(image.width) / f64::from(width),
        f64::from(image.height) / f64::from(height),
    );
    let resized_w = ((f64::from(image.width) / ratio) as u32).clamp(1, width);
    let resized_h = ((f64::from(image.height) / ratio) as u32).clamp(1, height);
    let source = Picture::from_raw(image.width, image.height, image.data.clone())
        .expect("a validated RGB image has width * height * 3 bytes");
    let resized = imageops::resize(
        &source,
        resized_w,
        resized_h,
        imageops::FilterType::Triangle,
    );
    let mut canvas = Picture::new(width, height);
    let pad_x = (width - resized_w) / 2;
    let pad_y = (height - resized_h) / 2;
    imageops::replace(&mut canvas, &resized, i64::from(pad_x), i64::from(pad_y));
    RgbImage {
        width,
        height,
        data: canvas.into_raw(),
    }
}

/// A black image (for a camera key the world has no camera for).
pub fn black(width: u32, height: u32) -> RgbImage {
    RgbImage {
        width,
        height,
        data: vec![0; width as usize * height as usize * 3],
    }
}

/// A guidance mark: a ring of `colour` around the normalized image point
/// `at`, with a dot in its centre, drawn into `image`.
pub fn draw_mark(image: &mut RgbImage, at: [f64; 2], colour: [u8; 3]) {
    let (w, h) = (f64::from(image.width), f64::from(image.height));
    let (cx, cy) = (at[0] * (w - 1.0), at[1] * (h - 1.0));
    // Big enough to survive the resize to 224: ~3% of the longer side.
    let radius = 0.03 * w.max(h);
    let thickness = (radius / 4.0).max(1.5);
    let reach = (radius + thickness).ceil() as i64;
    for y in (cy as i64 - reach)..=(cy as i64 + reach) {
        for x in (cx as i64 - reach)..=(cx as i64 + reach) {
            if x < 0 || y < 0 || x >= image.width as i64 || y >= image.height as i64 {
                continue;
            }
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            if (d - radius).abs() <= thickness / 2.0 || d <= thickness / 2.0 {
                let i = (y as usize * image.width as usize + x as usize) * 3;
                image.data[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(width: u32, height: u32, v: u8) -> RgbImage {
        RgbImage {
            width,
            height,
            data: vec![v; width as usize * height as usize * 3],
        }
    }

    #[test]
    fn a_wide_image_is_padded_top_and_bottom_like_openpi() {
        // 640x480 -> ratio 640/224: 224 x int(168.0) = 168, pad int(56/2) = 28.
        let out = resize_with_pad(&flat(640, 480, 200), 224, 224);
        assert_eq!((out.width, out.height), (224, 224));
        let row = |y: usize| &out.data[y * 224 * 3..(y + 1) * 224 * 3];
        assert!(row(27).iter().all(|&v| v == 0));
        assert!(row(28).iter().all(|&v| v == 200));
        assert!(row(195).iter().all(|&v| v == 200));
        assert!(row(196).iter().all(|&v| v == 0));
        // A tall one is padded left and right.
        let out = resize_with_pad(&flat(100, 300, 9), 224, 224);
        // ratio 300/224: width int(74.66) = 74, pad int(150/2) = 75.
        let px = |x: usize| out.data[(100 * 224 + x) * 3];
        assert_eq!((px(74), px(75), px(148), px(149)), (0, 9, 9, 0));
    }

    #[test]
    fn marks_land_where_the_point_is() {
        let mut im = flat(100, 100, 0);
        draw_mark(&mut im, [0.5, 0.25], [0, 255, 0]);
        let at = |x: usize, y: usize| &im.data[(y * 100 + x) * 3..(y * 100 + x) * 3 + 3];
        assert_eq!(at(50, 25), [0, 255, 0]);
        assert_eq!(at(50 + 3, 25), [0, 255, 0]);
        assert_eq!(at(90, 90), [0, 0, 0]);
    }
}
