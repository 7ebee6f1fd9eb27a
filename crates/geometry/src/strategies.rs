//! proptest strategies for the geometry types, so that users can write their
//! own properties on the projection math (feature `proptest`).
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
use crate::pixel::NormalizedPoint;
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
