//! proptest strategies for the geometry types, so that users can write their
//! own properties on the projection math (feature `proptest`), and a small
//! synthetic tabletop depth renderer ([`render_tabletop_depth`]) for
//! properties of what is computed from depth (grasps).
//!
//! ```
//! use proptest::prelude::*;
//! use pvla_geometry::strategies::{camera, depth_m, normalized_point};
//!
//! proptest!(|(cam in camera(), p in normalized_point(), d in depth_m())| {
//!     let px = p.to_pixel(cam.width(), cam.height()).unwrap();
//!     let back = cam.project(cam.unproject(px, d).unwrap()).unwrap();
//!     prop_assert!((back.u() - px.u()).abs() < 1e-6);
//! });
//! ```

use glam::{DQuat, DVec3};
use proptest::prelude::*;

use crate::calibration::PointCorrespondence;
use crate::camera::PinholeCamera;
use crate::pixel::{NormalizedPoint, PixelPoint};
use crate::transform::RigidTransform;

/// Cameras from 2x2 to 1280x960, focal lengths 0.3 to 3 times the width
/// (fx and fy independent), principal point in the middle 40 % of the image.
pub fn camera() -> impl Strategy<Value = PinholeCamera> {
    (2u32..=1280, 2u32..=960)
        .prop_flat_map(|(w, h)| {
            let (wf, hf) = (f64::from(w), f64::from(h));
            (
                Just((w, h)),
                0.3 * wf..3.0 * wf,
                0.3 * wf..3.0 * wf,
                0.3 * (wf - 1.0)..=0.7 * (wf - 1.0),
                0.3 * (hf - 1.0)..=0.7 * (hf - 1.0),
            )
        })
        .prop_map(|((w, h), fx, fy, cx, cy)| {
            PinholeCamera::new(w, h, fx, fy, cx, cy).expect("the ranges above are valid")
        })
}

/// Rotations uniform on SO(3) (Shoemake's subgroup algorithm) and
/// translations in [-2, 2]^3 m.
pub fn rigid_transform() -> impl Strategy<Value = RigidTransform> {
    (unit_quaternion(), prop::array::uniform3(-2.0f64..2.0)).prop_map(|(q, t)| {
        RigidTransform::new(q, DVec3::from_array(t)).expect("a unit quaternion and finite t")
    })
}

/// Uniformly random unit quaternions.
pub fn unit_quaternion() -> impl Strategy<Value = DQuat> {
    (0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0).prop_map(|(u1, u2, u3)| {
        let tau = std::f64::consts::TAU;
        let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
        DQuat::from_xyzw(
            a * (tau * u2).sin(),
            a * (tau * u2).cos(),
            b * (tau * u3).sin(),
            b * (tau * u3).cos(),
        )
        .normalize()
    })
}

/// Normalized points: uniform in [0, 1]^2, with the four corners and the
/// edges drawn often, since that is where mappings go wrong.
pub fn normalized_point() -> impl Strategy<Value = NormalizedPoint> {
    let coordinate = prop_oneof![
        3 => 0.0f64..=1.0,
        1 => Just(0.0),
        1 => Just(1.0),
    ];
    (coordinate.clone(), coordinate)
        .prop_map(|(x, y)| NormalizedPoint::new(x, y).expect("in [0, 1]"))
}

/// Depths a tabletop camera sees, 0.1 to 10 m.
pub fn depth_m() -> impl Strategy<Value = f64> {
    0.1f64..10.0
}

/// A random T_r<-c with 3 to 12 noiseless correspondences: camera points in
/// a viewing frustum-like box [-1, 1] x [-1, 1] x [0.2, 3] m, robot points
/// their exact images. Nearly collinear sets (second principal spread under
/// 5 % of the first) are filtered out.
pub fn correspondences() -> impl Strategy<Value = (RigidTransform, Vec<PointCorrespondence>)> {
    let point = (-1.0f64..1.0, -1.0f64..1.0, 0.2f64..3.0).prop_map(|(x, y, z)| DVec3::new(x, y, z));
    let points = prop::collection::vec(point, 3..=12)
        .prop_filter("points nearly collinear", |p| spread_ratio(p) > 0.05);
    (rigid_transform(), points).prop_map(|(truth, points)| {
        let pairs = points
            .into_iter()
            .map(|camera| PointCorrespondence {
                camera,
                robot: truth.transform_point(camera),
            })
            .collect();
        (truth, pairs)
    })
}

/// Second over first principal spread, by the largest distance from the
/// first-to-farthest line relative to its length: cheap and adequate here.
fn spread_ratio(points: &[DVec3]) -> f64 {
    let origin = points[0];
    let Some(far) = points
        .iter()
        .copied()
        .max_by(|a, b| (*a - origin).length().total_cmp(&(*b - origin).length()))
    else {
        return 0.0;
    };
    let axis = far - origin;
    let length = axis.length();
    if length == 0.0 {
        return 0.0;
    }
    let off = points
        .iter()
        .map(|p| (*p - origin).cross(axis).length() / length)
        .fold(0.0, f64::max);
    off / length
}

/// A box in a synthetic tabletop scene: centre, full side lengths along its
/// own axes, and yaw about the robot's +z (its x axis is
/// (cos yaw, sin yaw, 0)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub centre: DVec3,
    pub size: DVec3,
    pub yaw_rad: f64,
}

impl SceneBox {
    /// A box of `size` resting on a table at height `table_z`, its footprint
    /// centred at (`x`, `y`).
    pub fn on_table(table_z: f64, x: f64, y: f64, yaw_rad: f64, size: DVec3) -> Self {
        Self {
            centre: DVec3::new(x, y, table_z + size.z / 2.0),
            size,
            yaw_rad,
        }
    }

    /// The centre of the top face.
    pub fn top_centre(&self) -> DVec3 {
        self.centre + DVec3::Z * (self.size.z / 2.0)
    }

    /// The unit direction of the box's own x axis in the robot frame.
    pub fn x_axis(&self) -> DVec3 {
        DVec3::new(self.yaw_rad.cos(), self.yaw_rad.sin(), 0.0)
    }

    /// The unit direction of the box's own y axis in the robot frame.
    pub fn y_axis(&self) -> DVec3 {
        DVec3::new(-self.yaw_rad.sin(), self.yaw_rad.cos(), 0.0)
    }

    /// The smallest s >= 0 with `origin + s direction` on the box, by the slab
    /// method in the box's frame; `None` when the ray misses.
    pub fn ray_hit(&self, origin: DVec3, direction: DVec3) -> Option<f64> {
        let (c, s) = (self.yaw_rad.cos(), self.yaw_rad.sin());
        let to_local = |v: DVec3| DVec3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
        let o = to_local(origin - self.centre);
        let d = to_local(direction);
        let half = self.size / 2.0;
        let (mut near, mut far) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            if d[k].abs() < 1e-15 {
                if o[k].abs() > half[k] {
                    return None;
                }
                continue;
            }
            let (a, b) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
            near = near.max(a.min(b));
            far = far.min(a.max(b));
        }
        (near <= far).then_some(near)
    }
}

/// A row-major z-depth image (metres, f32) of a horizontal table plane at
/// robot height `table_z` with `boxes` on it, as seen by `camera` at
/// `robot_from_camera`: one ray per pixel centre, the nearest hit wins,
/// pixels that hit nothing read 0 (no reading). No noise, no holes: tests
/// add their own.
///
/// ```
/// use glam::DVec3;
/// use pvla_geometry::CameraPreset;
/// use pvla_geometry::strategies::{render_tabletop_depth, SceneBox};
/// let preset = CameraPreset::simpler_env_3rd_view();
/// let cube = SceneBox::on_table(0.0, 0.3, 0.05, 0.3, DVec3::splat(0.03));
/// let depth = render_tabletop_depth(&preset.camera, &preset.robot_from_camera, 0.0, &[cube]);
/// assert_eq!(depth.len(), 640 * 480);
/// assert!(depth.iter().all(|d| d.is_finite() && *d >= 0.0));
/// ```
pub fn render_tabletop_depth(
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    table_z: f64,
    boxes: &[SceneBox],
) -> Vec<f32> {
    let origin = robot_from_camera.translation();
    let mut depth = Vec::with_capacity(camera.width() as usize * camera.height() as usize);
    for v in 0..camera.height() {
        for u in 0..camera.width() {
            let pixel = PixelPoint::new(f64::from(u), f64::from(v)).expect("finite");
            // The camera-frame ray has z = 1, so the ray parameter is the z-depth.
            let direction = robot_from_camera.transform_vector(camera.ray(pixel));
            let table = (direction.z < 0.0 && origin.z > table_z)
                .then(|| (table_z - origin.z) / direction.z);
            let hit = boxes
                .iter()
                .filter_map(|b| b.ray_hit(origin, direction))
                .chain(table)
                .fold(f64::INFINITY, f64::min);
            depth.push(if hit.is_finite() { hit as f32 } else { 0.0 });
        }
    }
    depth
}
