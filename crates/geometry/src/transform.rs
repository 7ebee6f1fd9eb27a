//! Rigid transforms (rotation + translation) in f64, the frame changes of the
//! pipeline: T_r<-c maps camera-frame points into the robot frame.
//!
//! Naming: `a_from_b` is the transform that maps coordinates in frame b to
//! frame a, so `robot_from_camera * camera_from_object = robot_from_object`.
//! Quaternion arrays always say their order in the function name
//! (`wxyz` as cuRobo and ManiSkill use, `xyzw` as glam, ROS and our
//! execution contracts use).

use std::ops::Mul;

use glam::{DMat3, DMat4, DQuat, DVec3, DVec4};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};

/// Tolerance for accepting a 4x4 matrix as rigid (orthonormality and the
/// homogeneous row); loose enough for matrices printed with ~7 digits.
pub const RIGID_TOLERANCE: f64 = 1e-6;

/// A proper rigid transform: x -> R x + t with R a rotation (unit quaternion).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RigidTransformRecord", into = "RigidTransformRecord")]
pub struct RigidTransform {
    rotation: DQuat,
    translation: DVec3,
}

/// The serialized form: order of the quaternion named in the field.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigidTransformRecord {
    translation: [f64; 3],
    rotation_xyzw: [f64; 4],
}

impl TryFrom<RigidTransformRecord> for RigidTransform {
    type Error = GeometryError;

    fn try_from(r: RigidTransformRecord) -> Result<Self> {
        RigidTransform::from_quat_xyzw(DVec3::from_array(r.translation), r.rotation_xyzw)
    }
}

impl From<RigidTransform> for RigidTransformRecord {
    fn from(t: RigidTransform) -> Self {
        Self {
            translation: t.translation.to_array(),
            rotation_xyzw: t.to_quat_xyzw(),
        }
    }
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl RigidTransform {
    pub const IDENTITY: Self = Self {
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    /// A transform from a rotation and a translation. The quaternion is
    /// normalized; a zero or non-finite quaternion or translation is an error.
    pub fn new(rotation: DQuat, translation: DVec3) -> Result<Self> {
        let rotation = normalize_quat(rotation, "xyzw", rotation.to_array())?;
        check_translation(translation)?;
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// A pure translation.
    pub fn from_translation(translation: DVec3) -> Result<Self> {
        Self::new(DQuat::IDENTITY, translation)
    }

    /// From a translation and a quaternion given as `[w, x, y, z]`.
    ///
    /// ```
    /// use glam::DVec3;
    /// use pvla_geometry::RigidTransform;
    /// // 90 degrees about z, not normalized on input.
    /// let s = std::f64::consts::FRAC_1_SQRT_2;
    /// let t = RigidTransform::from_quat_wxyz(DVec3::ZERO, [2.0 * s, 0.0, 0.0, 2.0 * s]).unwrap();
    /// let p = t.transform_point(DVec3::X);
    /// assert!((p - DVec3::Y).length() < 1e-12);
    /// assert!(RigidTransform::from_quat_wxyz(DVec3::ZERO, [0.0; 4]).is_err());
    /// ```
    pub fn from_quat_wxyz(translation: DVec3, [w, x, y, z]: [f64; 4]) -> Result<Self> {
        let rotation = normalize_quat(DQuat::from_xyzw(x, y, z, w), "wxyz", [w, x, y, z])?;
        check_translation(translation)?;
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// From a translation and a quaternion given as `[x, y, z, w]`.
    pub fn from_quat_xyzw(translation: DVec3, xyzw: [f64; 4]) -> Result<Self> {
        let rotation = normalize_quat(DQuat::from_array(xyzw), "xyzw", xyzw)?;
        check_translation(translation)?;
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// The rotation as `[w, x, y, z]`, with w >= 0 (q and -q are the same
    /// rotation; this picks one so output is deterministic).
    pub fn to_quat_wxyz(&self) -> [f64; 4] {
        let q = canonical(self.rotation);
        [q.w, q.x, q.y, q.z]
    }

    /// The rotation as `[x, y, z, w]`, with w >= 0.
    pub fn to_quat_xyzw(&self) -> [f64; 4] {
        canonical(self.rotation).to_array()
    }

    /// The unit rotation quaternion.
    pub fn rotation(&self) -> DQuat {
        self.rotation
    }

    /// The translation (the image of the origin).
    pub fn translation(&self) -> DVec3 {
        self.translation
    }

    /// The rotation as a 3x3 matrix.
    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_quat(self.rotation)
    }

    /// The inverse transform: x -> R^T (x - t).
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.conjugate();
        Self {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    /// Maps a point: R p + t.
    pub fn transform_point(&self, point: DVec3) -> DVec3 {
        self.rotation * point + self.translation
    }

    /// Maps a direction (no translation): R v.
    pub fn transform_vector(&self, vector: DVec3) -> DVec3 {
        self.rotation * vector
    }

    /// The pose (world_from_camera) of an OpenCV camera at `eye` looking at
    /// `target`: its z axis points from `eye` to `target`, its y axis (image
    /// down) points away from `up` as far as the view direction allows.
    ///
    /// ```
    /// use glam::DVec3;
    /// use pvla_geometry::RigidTransform;
    /// let pose = RigidTransform::look_at(DVec3::new(0.0, 0.0, 1.0), DVec3::ZERO, DVec3::Y).unwrap();
    /// // The camera looks down -z of the world.
    /// assert!((pose.transform_vector(DVec3::Z) + DVec3::Z).length() < 1e-12);
    /// ```
    pub fn look_at(eye: DVec3, target: DVec3, up: DVec3) -> Result<Self> {
        if !(eye.is_finite() && target.is_finite() && up.is_finite()) {
            return Err(GeometryError::DegenerateLookAt {
                reason: "eye, target and up must be finite",
            });
        }
        let forward = (target - eye)
            .try_normalize()
            .ok_or(GeometryError::DegenerateLookAt {
                reason: "eye and target coincide",
            })?;
        let up = up.try_normalize().ok_or(GeometryError::DegenerateLookAt {
            reason: "up is zero",
        })?;
        let side = forward.cross(up);
        if side.length() < 1e-9 {
            return Err(GeometryError::DegenerateLookAt {
                reason: "up is parallel to the viewing direction",
            });
        }
        let right = side.normalize();
        let down = forward.cross(right);
        let rotation = DQuat::from_mat3(&DMat3::from_cols(right, down, forward));
        Self::new(rotation, eye)
    }

    /// The homogeneous 4x4 matrix [R t; 0 1].
    pub fn to_matrix(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation)
    }

    /// From a homogeneous 4x4 matrix; errors unless the last row is
    /// [0 0 0 1], the upper-left block is orthonormal with determinant +1
    /// (all within [`RIGID_TOLERANCE`]) and every entry is finite.
    pub fn from_matrix(m: DMat4) -> Result<Self> {
        if !m.is_finite() {
            return Err(GeometryError::NotRigid {
                reason: "an entry is not finite".into(),
            });
        }
        let last_row = m.row(3);
        if (last_row - DVec4::W).abs().max_element() > RIGID_TOLERANCE {
            return Err(GeometryError::NotRigid {
                reason: format!(
                    "last row is {:?}, expected [0, 0, 0, 1]",
                    last_row.to_array()
                ),
            });
        }
        let r = DMat3::from_mat4(m);
        let gram = r.transpose() * r;
        let off = (gram - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |acc, e| acc.max(e.abs()));
        if off > RIGID_TOLERANCE {
            return Err(GeometryError::NotRigid {
                reason: format!("rotation block is not orthonormal (|R^T R - I| = {off:e})"),
            });
        }
        let det = r.determinant();
        if det < 0.0 {
            return Err(GeometryError::NotRigid {
                reason: format!("rotation block has determinant {det} (a reflection)"),
            });
        }
        Self::new(DQuat::from_mat3(&r), m.w_axis.truncate())
    }

    /// The angle (radians, in [0, pi]) of the rotation taking this
    /// transform's orientation to `other`'s. Computed from the chord
    /// |q1 -+ q2| = 2 sin(angle / 4), which stays accurate for tiny angles
    /// where an arccos of the dot product loses half the digits.
    pub fn rotation_angle_to(&self, other: &Self) -> f64 {
        let chord = (self.rotation - other.rotation)
            .length()
            .min((self.rotation + other.rotation).length());
        4.0 * (chord / 2.0).min(1.0).asin()
    }

    /// Whether two transforms agree within `tolerance` on translation
    /// (metres) and rotation angle (radians).
    pub fn abs_diff_eq(&self, other: &Self, tolerance: f64) -> bool {
        (self.translation - other.translation).length() <= tolerance
            && self.rotation_angle_to(other) <= tolerance
    }
}

impl Mul for RigidTransform {
    type Output = RigidTransform;

    /// Composition: `(a * b).transform_point(p) == a.transform_point(b.transform_point(p))`.
    fn mul(self, rhs: RigidTransform) -> RigidTransform {
        RigidTransform {
            // Renormalize so long chains do not drift off the unit sphere.
            rotation: (self.rotation * rhs.rotation).normalize(),
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

impl Mul<DVec3> for RigidTransform {
    type Output = DVec3;

    /// Applies the transform to a point.
    fn mul(self, point: DVec3) -> DVec3 {
        self.transform_point(point)
    }
}

fn normalize_quat(q: DQuat, order: &'static str, values: [f64; 4]) -> Result<DQuat> {
    if !q.is_finite() {
        return Err(GeometryError::InvalidQuaternion {
            order,
            values,
            reason: "a component is not finite",
        });
    }
    let norm = q.length();
    if norm < 1e-12 {
        return Err(GeometryError::InvalidQuaternion {
            order,
            values,
            reason: "its norm is zero",
        });
    }
    Ok(q / norm)
}

fn check_translation(t: DVec3) -> Result<()> {
    if t.is_finite() {
        Ok(())
    } else {
        Err(GeometryError::InvalidTranslation {
            values: t.to_array(),
        })
    }
}

fn canonical(q: DQuat) -> DQuat {
    if q.w < 0.0 { -q } else { q }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_orders_round_trip() {
        let t = RigidTransform::from_quat_wxyz(DVec3::new(1.0, 2.0, 3.0), [0.5, 0.5, 0.5, 0.5])
            .unwrap();
        assert_eq!(t.to_quat_wxyz(), [0.5, 0.5, 0.5, 0.5]);
        let xyzw = [0.1, -0.2, 0.3, 0.9];
        let u = RigidTransform::from_quat_xyzw(DVec3::ZERO, xyzw).unwrap();
        let back = u.to_quat_xyzw();
        let n = (0.01f64 + 0.04 + 0.09 + 0.81).sqrt();
        for (a, b) in back.iter().zip(xyzw) {
            assert!((a - b / n).abs() < 1e-15);
        }
        let wxyz = u.to_quat_wxyz();
        assert_eq!([wxyz[1], wxyz[2], wxyz[3], wxyz[0]], back);
    }

    #[test]
    fn rotation_angle_is_accurate_for_small_and_large_angles() {
        let a = RigidTransform::IDENTITY;
        for angle in [1e-13, 1e-7, 0.5, 3.0] {
            let b = RigidTransform::new(DQuat::from_rotation_y(angle), DVec3::ZERO).unwrap();
            let got = a.rotation_angle_to(&b);
            assert!(
                (got - angle).abs() <= 1e-15 + 1e-12 * angle,
                "{angle}: {got}"
            );
            // -q is the same rotation.
            let flipped = RigidTransform::new(-b.rotation(), DVec3::ZERO).unwrap();
            assert!((a.rotation_angle_to(&flipped) - angle).abs() <= 1e-12);
        }
    }

    #[test]
    fn canonical_sign() {
        let t = RigidTransform::from_quat_xyzw(DVec3::ZERO, [0.0, 0.0, 0.0, -1.0]).unwrap();
        assert_eq!(t.to_quat_xyzw(), [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn quaternion_errors_name_the_values() {
        let err = RigidTransform::from_quat_wxyz(DVec3::ZERO, [0.0; 4]).unwrap_err();
        assert!(
            err.to_string().contains("wxyz [0.0, 0.0, 0.0, 0.0]"),
            "{err}"
        );
        assert!(matches!(
            RigidTransform::from_quat_xyzw(DVec3::ZERO, [f64::NAN, 0.0, 0.0, 1.0]),
            Err(GeometryError::InvalidQuaternion { order: "xyzw", .. })
        ));
        assert!(matches!(
            RigidTransform::from_translation(DVec3::new(0.0, f64::INFINITY, 0.0)),
            Err(GeometryError::InvalidTranslation { .. })
        ));
    }

    #[test]
    fn matrix_round_trip_and_rejections() {
        let t = RigidTransform::from_quat_wxyz(DVec3::new(0.1, -0.2, 0.3), [0.9, 0.1, 0.3, 0.2])
            .unwrap();
        let back = RigidTransform::from_matrix(t.to_matrix()).unwrap();
        assert!(back.abs_diff_eq(&t, 1e-12));

        let scaled = DMat4::from_scale(DVec3::splat(2.0));
        assert!(matches!(
            RigidTransform::from_matrix(scaled),
            Err(GeometryError::NotRigid { .. })
        ));
        let mirror = DMat4::from_scale(DVec3::new(1.0, 1.0, -1.0));
        let err = RigidTransform::from_matrix(mirror).unwrap_err();
        assert!(err.to_string().contains("determinant -1"), "{err}");
        let mut projective = DMat4::IDENTITY;
        projective.x_axis.w = 0.5;
        let err = RigidTransform::from_matrix(projective).unwrap_err();
        assert!(err.to_string().contains("last row"), "{err}");
        let mut nan = DMat4::IDENTITY;
        nan.w_axis.x = f64::NAN;
        assert!(RigidTransform::from_matrix(nan).is_err());
    }

    #[test]
    fn look_at_axes_and_errors() {
        let eye = DVec3::new(1.0, 2.0, 3.0);
        let target = DVec3::new(1.0, 2.0, 0.0);
        let pose = RigidTransform::look_at(eye, target, DVec3::Y).unwrap();
        assert!((pose.transform_point(DVec3::new(0.0, 0.0, 3.0)) - target).length() < 1e-12);
        // Image down is the world's -y here (up = +y).
        assert!((pose.transform_vector(DVec3::Y) + DVec3::Y).length() < 1e-12);
        assert!(matches!(
            RigidTransform::look_at(eye, eye, DVec3::Z),
            Err(GeometryError::DegenerateLookAt { .. })
        ));
        assert!(matches!(
            RigidTransform::look_at(eye, target, DVec3::Z),
            Err(GeometryError::DegenerateLookAt { .. })
        ));
        assert!(RigidTransform::look_at(eye, target, DVec3::ZERO).is_err());
    }

    #[test]
    fn compose_and_inverse() {
        let a = RigidTransform::from_quat_wxyz(DVec3::new(1.0, 0.0, 0.0), [0.8, 0.2, 0.1, 0.4])
            .unwrap();
        let b = RigidTransform::from_quat_xyzw(DVec3::new(0.0, 2.0, -1.0), [0.3, 0.1, 0.0, 0.9])
            .unwrap();
        let p = DVec3::new(0.3, -0.7, 1.1);
        let composed = (a * b) * p;
        assert!((composed - a.transform_point(b.transform_point(p))).length() < 1e-12);
        assert!((a * a.inverse()).abs_diff_eq(&RigidTransform::IDENTITY, 1e-12));
    }

    #[test]
    fn serde_round_trip_names_the_order_and_validates() {
        let t = RigidTransform::from_quat_xyzw(DVec3::new(1.0, 2.0, 3.0), [0.0, 0.0, 0.6, 0.8])
            .unwrap();
        let json = serde_json::to_string(&t).unwrap();
        assert_eq!(
            json,
            r#"{"translation":[1.0,2.0,3.0],"rotation_xyzw":[0.0,0.0,0.6,0.8]}"#
        );
        let back: RigidTransform = serde_json::from_str(&json).unwrap();
        assert!(back.abs_diff_eq(&t, 1e-15));
        let err = serde_json::from_str::<RigidTransform>(
            r#"{"translation":[0,0,0],"rotation_xyzw":[0,0,0,0]}"#,
        )
        .unwrap_err();
        assert!(err.to_string().contains("norm is zero"), "{err}");
    }
}
