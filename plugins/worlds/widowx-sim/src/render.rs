//! A software rasterizer: RGB, depth in metres and per-pixel instance and part
//! ids from a pinhole camera, without a GPU.
//!
//! Triangles are culled when facing away, clipped against a near plane,
//! rasterized over their pixel bounding box with incremental edge functions,
//! depth-tested on optical z (interpolated as 1/z, which is affine in screen
//! space) and shaded flat with a Lambert term. A mild texture noise, a hash of
//! the pixel and the instance, keeps surfaces from looking like flat paint
//! while staying deterministic.

use glam::{DQuat, DVec3, Vec3};

use crate::mesh::TriMesh;
use pvla_geometry::PosedCamera;

/// Instance id of pixels that saw nothing.
pub const BACKGROUND: u16 = 0;
/// Closest depth drawn, metres.
const NEAR: f32 = 0.02;

/// One mesh to draw.
#[derive(Debug, Clone, Copy)]
pub struct RenderItem<'a> {
    /// Mesh in its own frame.
    pub mesh: &'a TriMesh,
    /// Pose of that frame in the robot frame.
    pub rotation: DQuat,
    pub translation: DVec3,
    /// Albedo in [0,1].
    pub color: [f32; 3],
    /// Non-zero instance id written to the instance buffer.
    pub instance: u16,
    /// Part index within the instance, written to the part buffer.
    pub part: u8,
}

/// Light and noise of one render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the light, robot frame.
    pub direction: DVec3,
    pub ambient: f32,
    pub diffuse: f32,
    /// Relative amplitude of the texture noise.
    pub noise: f32,
    /// Background colour, 8-bit.
    pub background: [u8; 3],
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            direction: DVec3::new(0.3, 0.2, 1.0).normalize(),
            ambient: 0.45,
            diffuse: 0.6,
            noise: 0.05,
            background: [168, 176, 186],
        }
    }
}

/// The buffers of one render, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// 8-bit RGB, `width * height * 3`.
    pub rgb: Vec<u8>,
    /// Optical depth in metres, 0 where nothing was drawn.
    pub depth: Vec<f32>,
    /// Instance id per pixel, [`BACKGROUND`] where nothing was drawn.
    pub instance: Vec<u16>,
    /// Part index within the instance.
    pub part: Vec<u8>,
}

impl Frame {
    fn new(width: u32, height: u32, background: [u8; 3]) -> Frame {
        let n = (width * height) as usize;
        Frame {
            width,
            height,
            rgb: background.repeat(n),
            depth: vec![0.0; n],
            instance: vec![BACKGROUND; n],
            part: vec![0; n],
        }
    }

    /// Boolean mask of the pixels where `select(instance, part)` holds.
    pub fn mask(&self, select: impl Fn(u16, u8) -> bool) -> Vec<bool> {
        self.instance
            .iter()
            .zip(&self.part)
            .map(|(&i, &p)| i != BACKGROUND && select(i, p))
            .collect()
    }

    /// The RGB buffer as the contracts' image type.
    pub fn rgb_image(&self) -> pvla_interface::RgbImage {
        pvla_interface::RgbImage {
            width: self.width,
            height: self.height,
            data: self.rgb.clone(),
        }
    }
}

/// A vertex in the optical frame.
#[derive(Debug, Clone, Copy)]
struct ViewVertex(Vec3);

/// Render `items` seen by `camera`.
pub fn render(camera: &PosedCamera, items: &[RenderItem<'_>], lighting: &Lighting) -> Frame {
    let mut frame = Frame::new(camera.width(), camera.height(), lighting.background);
    let view_rotation = camera.robot_from_camera.rotation().inverse();
    let camera_position = camera.robot_from_camera.translation();
    let light = (view_rotation * lighting.direction).as_vec3();
    let intr = Intrinsics {
        fx: camera.intrinsics.fx() as f32,
        fy: camera.intrinsics.fy() as f32,
        cx: camera.intrinsics.cx() as f32,
        cy: camera.intrinsics.cy() as f32,
    };
    let mut view = Vec::new();
    for item in items {
        // Object -> optical in one rotation and translation.
        let rotation = view_rotation * item.rotation;
        let translation = view_rotation * (item.translation - camera_position);
        view.clear();
        view.extend(
            item.mesh
                .vertices
                .iter()
                .map(|v| ViewVertex((rotation * *v + translation).as_vec3())),
        );
        let albedo = Vec3::from_array(item.color);
        for tri in &item.mesh.triangles {
            let [a, b, c] = tri.map(|i| view[i as usize].0);
            let normal = (b - a).cross(c - a);
            // Back-face culling: the camera sits at the optical origin.
            if normal.dot(a) >= 0.0 {
                continue;
            }
            let normal = normal.normalize_or_zero();
            let shade = lighting.ambient + lighting.diffuse * normal.dot(light).max(0.0);
            let color = albedo * shade;
            let style = Style {
                color,
                noise: lighting.noise,
                instance: item.instance,
                part: item.part,
            };
            for clipped in clip_near([a, b, c]).iter().flatten() {
                rasterize(&mut frame, &intr, clipped, &style);
            }
        }
    }
    frame
}

#[derive(Debug, Clone, Copy)]
struct Intrinsics {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

#[derive(Debug, Clone, Copy)]
struct Style {
    color: Vec3,
    noise: f32,
    instance: u16,
    part: u8,
}

/// Clip a triangle to `z >= NEAR`: zero, one or two triangles.
fn clip_near(t: [Vec3; 3]) -> [Option<[Vec3; 3]>; 2] {
    let inside = t.map(|v| v.z >= NEAR);
    match inside.iter().filter(|&&i| i).count() {
        3 => [Some(t), None],
        0 => [None, None],
        n => {
            // Sutherland-Hodgman against one plane, keeping the winding.
            let mut poly: Vec<Vec3> = Vec::with_capacity(4);
            for i in 0..3 {
                let (p, q) = (t[i], t[(i + 1) % 3]);
                if inside[i] {
                    poly.push(p);
                }
                if inside[i] != inside[(i + 1) % 3] {
                    let s = (NEAR - p.z) / (q.z - p.z);
                    poly.push(p + (q - p) * s);
                }
            }
            if n == 1 {
                [Some([poly[0], poly[1], poly[2]]), None]
            } else {
                [
                    Some([poly[0], poly[1], poly[2]]),
                    Some([poly[0], poly[2], poly[3]]),
                ]
            }
        }
    }
}

/// Deterministic per-pixel noise in [-1, 1].
fn hash_noise(x: u32, y: u32, instance: u16) -> f32 {
    let mut h = x.wrapping_mul(0x9E37_79B1)
        ^ y.wrapping_mul(0x85EB_CA77)
        ^ u32::from(instance).wrapping_mul(0xC2B2_AE3D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h & 0xFFFF) as f32 / 32767.5 - 1.0
}

fn rasterize(frame: &mut Frame, k: &Intrinsics, t: &[Vec3; 3], style: &Style) {
    let (w, h) = (frame.width as i64, frame.height as i64);
    let p = t.map(|v| (k.fx * v.x / v.z + k.cx, k.fy * v.y / v.z + k.cy, 1.0 / v.z));
    let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
    if area.abs() < 1e-12 {
        return;
    }
    let min_x = p
        .iter()
        .map(|q| q.0)
        .fold(f32::INFINITY, f32::min)
        .ceil()
        .max(0.0) as i64;
    let max_x = (p
        .iter()
        .map(|q| q.0)
        .fold(f32::NEG_INFINITY, f32::max)
        .floor() as i64)
        .min(w - 1);
    let min_y = p
        .iter()
        .map(|q| q.1)
        .fold(f32::INFINITY, f32::min)
        .ceil()
        .max(0.0) as i64;
    let max_y = (p
        .iter()
        .map(|q| q.1)
        .fold(f32::NEG_INFINITY, f32::max)
        .floor() as i64)
        .min(h - 1);
    if min_x > max_x || min_y > max_y {
        return;
    }
    let inv_area = 1.0 / area;
    // Edge function of the edge opposite vertex i, as a*x + b*y + c, scaled
    // so that it is vertex i's barycentric weight.
    let edge = |i: usize| {
        let (a, b) = (p[(i + 1) % 3], p[(i + 2) % 3]);
        let ea = (a.1 - b.1) * inv_area;
        let eb = (b.0 - a.0) * inv_area;
        let ec = (a.0 * b.1 - a.1 * b.0) * inv_area;
        (ea, eb, ec)
    };
    let e = [edge(0), edge(1), edge(2)];
    let (x0, y0) = (min_x as f32, min_y as f32);
    let base = [
        e[0].0 * x0 + e[0].1 * y0 + e[0].2,
        e[1].0 * x0 + e[1].1 * y0 + e[1].2,
        e[2].0 * x0 + e[2].1 * y0 + e[2].2,
    ];
    let [r, g, b] = style.color.to_array();
    for y in min_y..=max_y {
        let dy = (y - min_y) as f32;
        let mut w0 = base[0] + e[0].1 * dy;
        let mut w1 = base[1] + e[1].1 * dy;
        let mut w2 = base[2] + e[2].1 * dy;
        let row = (y * w) as usize;
        for x in min_x..=max_x {
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                let inv_z = w0 * p[0].2 + w1 * p[1].2 + w2 * p[2].2;
                let z = 1.0 / inv_z;
                let i = row + x as usize;
                let d = frame.depth[i];
                if d == 0.0 || z < d {
                    frame.depth[i] = z;
                    frame.instance[i] = style.instance;
                    frame.part[i] = style.part;
                    let n = 1.0 + style.noise * hash_noise(x as u32, y as u32, style.instance);
                    let px = &mut frame.rgb[3 * i..3 * i + 3];
                    px[0] = (r * n * 255.0).clamp(0.0, 255.0) as u8;
                    px[1] = (g * n * 255.0).clamp(0.0, 255.0) as u8;
                    px[2] = (b * n * 255.0).clamp(0.0, 255.0) as u8;
                }
            }
            w0 += e[0].0;
            w1 += e[1].0;
            w2 += e[2].0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Primitive;

    /// A cube in front of the camera shows up where the camera projects its
    /// centre, at the depth of its near face.
    #[test]
    fn cube_lands_where_it_projects() {
        let cam = crate::camera::simpler_camera(320, 240).unwrap();
        let mesh = Primitive::Box {
            half: DVec3::splat(0.02),
        }
        .mesh();
        let centre = DVec3::new(0.3, 0.0, 0.02);
        let items = [RenderItem {
            mesh: &mesh,
            rotation: DQuat::IDENTITY,
            translation: centre,
            color: [0.5, 0.5, 0.5],
            instance: 7,
            part: 2,
        }];
        let frame = render(&cam, &items, &Lighting::default());
        let (pixel, z) = cam.project(centre).unwrap();
        let (u, v) = (pixel.u(), pixel.v());
        let i = v.round() as usize * 320 + u.round() as usize;
        assert_eq!(frame.instance[i], 7);
        assert_eq!(frame.part[i], 2);
        let d = f64::from(frame.depth[i]);
        assert!(d < z && d > z - 0.05, "depth {d} vs centre depth {z}");
        // A pixel far from the cube is background.
        assert_eq!(frame.instance[0], BACKGROUND);
        assert_eq!(frame.depth[0], 0.0);
    }

    /// The nearer of two overlapping boxes wins the depth test, whatever the
    /// drawing order.
    #[test]
    fn depth_test_keeps_the_nearest() {
        let cam = crate::camera::simpler_camera(160, 120).unwrap();
        let mesh = Primitive::Box {
            half: DVec3::splat(0.03),
        }
        .mesh();
        let centre = pvla_geometry::PixelPoint::new(80.0, 60.0).unwrap();
        let far = cam.back_project(centre, 0.6).unwrap();
        let near = cam.back_project(centre, 0.4).unwrap();
        let item = |t: DVec3, id: u16| RenderItem {
            mesh: &mesh,
            rotation: DQuat::IDENTITY,
            translation: t,
            color: [1.0, 0.0, 0.0],
            instance: id,
            part: 0,
        };
        for items in [[item(far, 1), item(near, 2)], [item(near, 2), item(far, 1)]] {
            let frame = render(&cam, &items, &Lighting::default());
            assert_eq!(frame.instance[60 * 160 + 80], 2);
        }
    }

    #[test]
    fn clipping_keeps_the_visible_part() {
        let t = [
            Vec3::new(0.0, 0.0, -1.0),
            Vec3::new(1.0, 0.0, 1.0),
            Vec3::new(0.0, 1.0, 1.0),
        ];
        let out = clip_near(t);
        assert!(out[0].is_some() && out[1].is_some());
        for tri in out.iter().flatten() {
            assert!(tri.iter().all(|v| v.z >= NEAR - 1e-6));
        }
    }
}
