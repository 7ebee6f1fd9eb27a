//! The SimplerEnv Bridge third-view camera and pinhole projection.
//!
//! SimplerEnv mounts `3rd_view_camera` on `base_link` at p = [0, -0.16, 0.36]
//! with the ManiSkill quaternion (wxyz) [0.8992917, -0.09263245, 0.35892478,
//! 0.23209205]. A ManiSkill camera link has x forward, y left, z up; the
//! OpenCV optical frame used here (and in `pvla_interface::CameraModel`) has
//! x right, y down, z forward. So optical x = -link y, optical y = -link z,
//! optical z = link x, and `R_robot<-optical = R_robot<-link * M` with the
//! columns of `M` being the optical axes written in link coordinates.

use glam::{DMat3, DQuat, DVec3};
use pvla_interface::CameraModel;

use crate::SimError;

/// SimplerEnv's 640x480 intrinsics of `3rd_view_camera`.
pub const SIMPLER_WIDTH: u32 = 640;
pub const SIMPLER_HEIGHT: u32 = 480;
pub const SIMPLER_FX: f64 = 623.588;
pub const SIMPLER_FY: f64 = 623.588;
pub const SIMPLER_CX: f64 = 319.501;
pub const SIMPLER_CY: f64 = 239.545;
/// Camera link position in `base_link`, metres.
pub const SIMPLER_CAMERA_POSITION: [f64; 3] = [0.0, -0.16, 0.36];
/// Camera link orientation in `base_link`, ManiSkill wxyz.
pub const SIMPLER_CAMERA_LINK_WXYZ: [f64; 4] = [0.8992917, -0.09263245, 0.35892478, 0.23209205];

/// A pinhole camera with its pose in the robot frame (OpenCV optical axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Rotation robot <- optical.
    pub rotation: DQuat,
    /// Camera centre in the robot frame.
    pub position: DVec3,
}

impl Camera {
    /// SimplerEnv's `3rd_view_camera` at 640x480.
    pub fn simpler_env() -> Camera {
        let [w, x, y, z] = SIMPLER_CAMERA_LINK_WXYZ;
        let robot_from_link = DQuat::from_xyzw(x, y, z, w).normalize();
        let link_from_optical = DQuat::from_mat3(&DMat3::from_cols(
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(1.0, 0.0, 0.0),
        ));
        Camera {
            width: SIMPLER_WIDTH,
            height: SIMPLER_HEIGHT,
            fx: SIMPLER_FX,
            fy: SIMPLER_FY,
            cx: SIMPLER_CX,
            cy: SIMPLER_CY,
            rotation: (robot_from_link * link_from_optical).normalize(),
            position: DVec3::from_array(SIMPLER_CAMERA_POSITION),
        }
    }

    /// The same camera at another resolution. The image plane is scaled, so
    /// with pixel centres at integer coordinates `c' = (c + 0.5) s - 0.5` and
    /// `f' = f s` per axis: a scene point lands on the same normalized image
    /// point at every resolution.
    pub fn scaled(&self, width: u32, height: u32) -> Result<Camera, SimError> {
        if width < 8 || height < 8 || width > 8192 || height > 8192 {
            return Err(SimError::InvalidArgument(format!(
                "image size {width}x{height} is outside 8..=8192 per side"
            )));
        }
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Ok(Camera {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            ..*self
        })
    }

    /// A robot-frame point in the optical frame.
    pub fn to_optical(&self, p_robot: DVec3) -> DVec3 {
        self.rotation.inverse() * (p_robot - self.position)
    }

    /// Pixel (u, v) and depth (optical z) of a robot-frame point; `None`
    /// behind the camera.
    pub fn project(&self, p_robot: DVec3) -> Option<(f64, f64, f64)> {
        let p = self.to_optical(p_robot);
        (p.z > 1e-6).then(|| {
            (
                self.fx * p.x / p.z + self.cx,
                self.fy * p.y / p.z + self.cy,
                p.z,
            )
        })
    }

    /// Normalized image point (x right, y down, in [0,1] on the image) of a
    /// robot-frame point: pixel (u, v) = ((W-1)x, (H-1)y).
    pub fn project_normalized(&self, p_robot: DVec3) -> Option<[f64; 2]> {
        self.project(p_robot).map(|(u, v, _)| {
            [
                u / f64::from(self.width - 1),
                v / f64::from(self.height - 1),
            ]
        })
    }

    /// Robot-frame point at pixel (u, v) and optical depth `z`.
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> DVec3 {
        let p = DVec3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z);
        self.rotation * p + self.position
    }

    /// The boundary type.
    pub fn model(&self) -> CameraModel {
        let q = self.rotation;
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            robot_from_camera_translation: self.position.to_array(),
            robot_from_camera_rotation_xyzw: [q.x, q.y, q.z, q.w],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The optical axis is SimplerEnv's look direction [1, 0.553, -1.085].
    #[test]
    fn optical_axis_is_the_simpler_look_direction() {
        let cam = Camera::simpler_env();
        let forward = cam.rotation * DVec3::Z;
        let expected = DVec3::new(1.0, 0.553, -1.085).normalize();
        assert!(forward.dot(expected) > 0.99995, "forward {forward}");
        // Image x (right) has no upward component and image y points downward.
        let right = cam.rotation * DVec3::X;
        let down = cam.rotation * DVec3::Y;
        assert!(right.z.abs() < 0.05, "right {right}");
        assert!(down.z < 0.0, "down {down}");
    }

    #[test]
    fn projection_round_trips() {
        let cam = Camera::simpler_env();
        let p = DVec3::new(0.3, 0.05, 0.01);
        let (u, v, z) = cam.project(p).unwrap();
        assert!((cam.back_project(u, v, z) - p).length() < 1e-9);
        assert!((0.0..640.0).contains(&u) && (0.0..480.0).contains(&v));
    }

    /// A point's normalized image position does not depend on the resolution.
    #[test]
    fn scaled_intrinsics_are_consistent() {
        let cam = Camera::simpler_env();
        let small = cam.scaled(320, 240).unwrap();
        let p = DVec3::new(0.25, -0.05, 0.02);
        let (u, v, _) = cam.project(p).unwrap();
        let (us, vs, _) = small.project(p).unwrap();
        assert!(((u + 0.5) / 2.0 - 0.5 - us).abs() < 1e-9);
        assert!(((v + 0.5) / 2.0 - 0.5 - vs).abs() < 1e-9);
        assert!(cam.scaled(4, 4).is_err());
    }
}
