//! The pinhole camera model: intrinsics K, projection and back-projection,
//! rescaling to another resolution, construction from a field of view, a
//! camera placed in the robot frame, and the camera presets of the
//! simulators we imitate.
//!
//! Camera frame: OpenCV (x right, y down, z forward), metres. Pixel
//! convention: integer (u, v) are pixel centres (see [`crate::pixel`]), so
//! K maps a camera-frame point to the pixel the paper's
//! (u, v) = ((W - 1) x, (H - 1) y) refers to.
//!
//! Rescaling follows the same convention: the corner pixel centres stay at
//! the corners, u' = u (W' - 1) / (W - 1) and v' = v (H' - 1) / (H - 1), so
//! fx, cx scale by (W' - 1) / (W - 1) and fy, cy by (H' - 1) / (H - 1). Then
//! a 3D point has the *same normalized image coordinates* in both cameras:
//! projection commutes with rescaling, and a normalized point a head
//! predicts means the same ray at every resolution.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};
use crate::pixel::{PixelPoint, check_size};
use crate::transform::RigidTransform;

/// A pinhole camera without distortion: image size and K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PinholeCameraRecord", into = "PinholeCameraRecord")]
pub struct PinholeCamera {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PinholeCameraRecord {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl TryFrom<PinholeCameraRecord> for PinholeCamera {
    type Error = GeometryError;

    fn try_from(r: PinholeCameraRecord) -> Result<Self> {
        PinholeCamera::new(r.width, r.height, r.fx, r.fy, r.cx, r.cy)
    }
}

impl From<PinholeCamera> for PinholeCameraRecord {
    fn from(c: PinholeCamera) -> Self {
        Self {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        }
    }
}

/// Which side of the image a field of view spans.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FieldOfView {
    /// Across the width, radians.
    Horizontal(f64),
    /// Across the height, radians (ManiSkill / SAPIEN's `fovy`).
    Vertical(f64),
}

impl PinholeCamera {
    /// A camera of `width` x `height` pixels with focal lengths `fx`, `fy`
    /// (pixels, positive and finite) and principal point (`cx`, `cy`)
    /// (pixels, finite; it may lie outside the image, as after a crop).
    ///
    /// ```
    /// use pvla_geometry::PinholeCamera;
    /// let cam = PinholeCamera::new(640, 480, 600.0, 600.0, 319.5, 239.5).unwrap();
    /// assert_eq!(cam.width(), 640);
    /// assert!(PinholeCamera::new(640, 480, 0.0, 600.0, 319.5, 239.5).is_err());
    /// ```
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        check_size("camera image", width, height, 1)?;
        for (name, value) in [("fx", fx), ("fy", fy)] {
            if !value.is_finite() || value <= 0.0 {
                return Err(GeometryError::InvalidCamera {
                    name,
                    value,
                    reason: "a focal length must be positive and finite",
                });
            }
        }
        for (name, value) in [("cx", cx), ("cy", cy)] {
            if !value.is_finite() {
                return Err(GeometryError::InvalidCamera {
                    name,
                    value,
                    reason: "a principal point coordinate must be finite",
                });
            }
        }
        Ok(Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        })
    }

    /// A camera with square pixels and the principal point at the image
    /// centre ((W - 1) / 2, (H - 1) / 2), from a field of view:
    /// f = (side / 2) / tan(fov / 2), as SAPIEN computes it.
    ///
    /// ```
    /// use pvla_geometry::{FieldOfView, PinholeCamera};
    /// let cam = PinholeCamera::from_fov(640, 480, FieldOfView::Horizontal(std::f64::consts::FRAC_PI_2)).unwrap();
    /// assert!((cam.fx() - 320.0).abs() < 1e-9);
    /// assert_eq!(cam.cx(), 319.5);
    /// ```
    pub fn from_fov(width: u32, height: u32, fov: FieldOfView) -> Result<Self> {
        check_size("camera image", width, height, 1)?;
        let (fov_rad, side) = match fov {
            FieldOfView::Horizontal(a) => (a, width),
            FieldOfView::Vertical(a) => (a, height),
        };
        if !fov_rad.is_finite() || fov_rad <= 0.0 || fov_rad >= std::f64::consts::PI {
            return Err(GeometryError::InvalidFieldOfView { fov_rad });
        }
        let f = f64::from(side) / 2.0 / (fov_rad / 2.0).tan();
        Self::new(
            width,
            height,
            f,
            f,
            f64::from(width - 1) / 2.0,
            f64::from(height - 1) / 2.0,
        )
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn fx(&self) -> f64 {
        self.fx
    }

    pub fn fy(&self) -> f64 {
        self.fy
    }

    pub fn cx(&self) -> f64 {
        self.cx
    }

    pub fn cy(&self) -> f64 {
        self.cy
    }

    /// K as a 3x3 matrix.
    pub fn intrinsic_matrix(&self) -> DMat3 {
        DMat3::from_cols(
            DVec3::new(self.fx, 0.0, 0.0),
            DVec3::new(0.0, self.fy, 0.0),
            DVec3::new(self.cx, self.cy, 1.0),
        )
    }

    /// The pixel a camera-frame point projects to: (fx X/Z + cx, fy Y/Z + cy).
    /// The point must be in front of the camera (Z > 0, finite). The pixel may
    /// be outside the image.
    ///
    /// ```
    /// use glam::DVec3;
    /// use pvla_geometry::PinholeCamera;
    /// let cam = PinholeCamera::new(640, 480, 600.0, 600.0, 319.5, 239.5).unwrap();
    /// let px = cam.project(DVec3::new(0.1, 0.0, 1.0)).unwrap();
    /// assert!((px.u() - 379.5).abs() < 1e-12 && px.v() == 239.5);
    /// ```
    pub fn project(&self, point: DVec3) -> Result<PixelPoint> {
        if !point.is_finite() || point.z <= 0.0 {
            return Err(GeometryError::NotInFrontOfCamera {
                point: point.to_array(),
                z: point.z,
            });
        }
        PixelPoint::new(
            self.fx * point.x / point.z + self.cx,
            self.fy * point.y / point.z + self.cy,
        )
    }

    /// The ray K^-1 [u, v, 1]: the camera-frame point at depth Z = 1 that
    /// projects to `pixel`.
    pub fn ray(&self, pixel: PixelPoint) -> DVec3 {
        DVec3::new(
            (pixel.u() - self.cx) / self.fx,
            (pixel.v() - self.cy) / self.fy,
            1.0,
        )
    }

    /// The camera-frame point d K^-1 [u, v, 1] at z-depth `depth_m`
    /// (positive, finite; D is the distance along the optical axis, not
    /// along the ray, as in the paper).
    pub fn unproject(&self, pixel: PixelPoint, depth_m: f64) -> Result<DVec3> {
        if !depth_m.is_finite() || depth_m <= 0.0 {
            return Err(GeometryError::NotInFrontOfCamera {
                point: [pixel.u(), pixel.v(), depth_m],
                z: depth_m,
            });
        }
        Ok(self.ray(pixel) * depth_m)
    }

    /// The same camera at `new_width` x `new_height` (see the module docs for
    /// the convention). All sides, old and new, must be at least 2.
    ///
    /// ```
    /// use pvla_geometry::PinholeCamera;
    /// let cam = PinholeCamera::new(641, 481, 600.0, 600.0, 320.0, 240.0).unwrap();
    /// let half = cam.rescaled(321, 241).unwrap();
    /// assert_eq!((half.fx(), half.cx(), half.cy()), (300.0, 160.0, 120.0));
    /// ```
    pub fn rescaled(&self, new_width: u32, new_height: u32) -> Result<Self> {
        check_size("camera image", self.width, self.height, 2)?;
        check_size("rescaled camera image", new_width, new_height, 2)?;
        let sx = f64::from(new_width - 1) / f64::from(self.width - 1);
        let sy = f64::from(new_height - 1) / f64::from(self.height - 1);
        Self::new(
            new_width,
            new_height,
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
        )
    }
}

/// A camera placed in the robot frame: its intrinsics and T_r<-c. The one
/// camera model of the project: the simulator renders with it, the dataset
/// labels project with it and the geometry wrapper lifts with it, so that a
/// normalized point means the same ray everywhere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosedCamera {
    pub intrinsics: PinholeCamera,
    /// T_r<-c: OpenCV camera frame to the robot frame.
    pub robot_from_camera: RigidTransform,
}

impl PosedCamera {
    /// The same camera at another resolution, by [`PinholeCamera::rescaled`].
    pub fn rescaled(&self, width: u32, height: u32) -> Result<Self> {
        Ok(Self {
            intrinsics: self.intrinsics.rescaled(width, height)?,
            ..*self
        })
    }

    pub fn width(&self) -> u32 {
        self.intrinsics.width()
    }

    pub fn height(&self) -> u32 {
        self.intrinsics.height()
    }

    /// A robot-frame point in the camera (optical) frame.
    pub fn to_camera(&self, p_robot: DVec3) -> DVec3 {
        self.robot_from_camera.inverse().transform_point(p_robot)
    }

    /// Pixel (u, v) and depth (camera z) of a robot-frame point; `None` when
    /// it is not in front of the camera. The pixel may be outside the image.
    pub fn project(&self, p_robot: DVec3) -> Option<(PixelPoint, f64)> {
        let p = self.to_camera(p_robot);
        let pixel = self.intrinsics.project(p).ok()?;
        Some((pixel, p.z))
    }

    /// Normalized image coordinates (u / (W - 1), v / (H - 1)) of a
    /// robot-frame point, not clamped to [0, 1]; `None` when it is not in
    /// front of the camera.
    pub fn project_normalized(&self, p_robot: DVec3) -> Option<[f64; 2]> {
        let (pixel, _) = self.project(p_robot)?;
        Some([
            pixel.u() / f64::from(self.width().max(2) - 1),
            pixel.v() / f64::from(self.height().max(2) - 1),
        ])
    }

    /// The robot-frame point at `pixel` and camera z-depth `depth_m`.
    pub fn back_project(&self, pixel: PixelPoint, depth_m: f64) -> Result<DVec3> {
        let p = self.intrinsics.unproject(pixel, depth_m)?;
        Ok(self.robot_from_camera.transform_point(p))
    }
}

/// A named camera: intrinsics and its mounting pose in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPreset {
    pub name: &'static str,
    pub camera: PinholeCamera,
    /// T_r<-c: OpenCV camera frame to the robot's `base_link` frame.
    pub robot_from_camera: RigidTransform,
}

/// Names [`CameraPreset::by_name`] knows.
pub const CAMERA_PRESET_NAMES: &str = "simpler_env_3rd_view";

impl CameraPreset {
    /// A preset by name; an unknown name is an error listing the known ones.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "simpler_env_3rd_view" => Ok(Self::simpler_env_3rd_view()),
            _ => Err(GeometryError::UnknownCameraPreset {
                name: name.to_owned(),
                known: CAMERA_PRESET_NAMES,
            }),
        }
    }

    /// SimplerEnv's Bridge/WidowX `3rd_view_camera` (REFERENCE.md section 2):
    /// 640x480, fx = fy = 623.588, (cx, cy) = (319.501, 239.545).
    ///
    /// SimplerEnv mounts it on the robot's `base_link` at p = [0, -0.16, 0.36]
    /// with the ManiSkill quaternion wxyz [0.8992917, -0.09263245, 0.35892478,
    /// 0.23209205]. Because that pose is already relative to `base_link`
    /// (our robot frame), it is T_r<-c as it stands; the robot base's place
    /// in the world (xy (0.147, 0.028), z 0.870) does not enter. ManiSkill's
    /// camera link has x forward, y left, z up, so the OpenCV optical frame
    /// is that link rotated by the fixed R_link<-optical with columns
    /// (0, -1, 0), (0, 0, -1), (1, 0, 0): optical x (right) = link -y,
    /// optical y (down) = link -z, optical z (forward) = link x.
    ///
    /// ```
    /// use glam::DVec3;
    /// use pvla_geometry::CameraPreset;
    /// let preset = CameraPreset::simpler_env_3rd_view();
    /// let forward = preset.robot_from_camera.transform_vector(DVec3::Z);
    /// let expected = DVec3::new(1.0, 0.553, -1.085).normalize();
    /// assert!(forward.angle_between(expected) < 1e-3);
    /// ```
    pub fn simpler_env_3rd_view() -> Self {
        let camera = PinholeCamera {
            width: 640,
            height: 480,
            fx: 623.588,
            fy: 623.588,
            cx: 319.501,
            cy: 239.545,
        };
        let robot_from_link = RigidTransform::from_quat_wxyz(
            DVec3::new(0.0, -0.16, 0.36),
            [0.8992917, -0.09263245, 0.35892478, 0.23209205],
        )
        .expect("the preset's quaternion is a finite non-zero constant");
        Self {
            name: "simpler_env_3rd_view",
            camera,
            robot_from_camera: robot_from_link * link_from_optical(),
        }
    }

    /// The preset as a placed camera.
    pub fn posed(&self) -> PosedCamera {
        PosedCamera {
            intrinsics: self.camera,
            robot_from_camera: self.robot_from_camera,
        }
    }
}

/// R_link<-optical for a ManiSkill / SAPIEN camera link (x forward, y left,
/// z up) and the OpenCV optical frame (x right, y down, z forward).
fn link_from_optical() -> RigidTransform {
    let rotation = DMat3::from_cols(
        DVec3::new(0.0, -1.0, 0.0),
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::new(1.0, 0.0, 0.0),
    );
    RigidTransform::new(glam::DQuat::from_mat3(&rotation), DVec3::ZERO)
        .expect("a constant rotation matrix")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_rejects_each_bad_parameter() {
        let cases = [
            (PinholeCamera::new(0, 480, 1.0, 1.0, 0.0, 0.0), "0x480"),
            (PinholeCamera::new(640, 0, 1.0, 1.0, 0.0, 0.0), "640x0"),
            (PinholeCamera::new(640, 480, -1.0, 1.0, 0.0, 0.0), "fx = -1"),
            (
                PinholeCamera::new(640, 480, 1.0, f64::NAN, 0.0, 0.0),
                "fy = NaN",
            ),
            (
                PinholeCamera::new(640, 480, 1.0, 1.0, f64::INFINITY, 0.0),
                "cx = inf",
            ),
            (
                PinholeCamera::new(640, 480, 1.0, 1.0, 0.0, f64::NAN),
                "cy = NaN",
            ),
        ];
        for (result, needle) in cases {
            let err = result.unwrap_err().to_string();
            assert!(err.contains(needle), "{err:?} should mention {needle:?}");
        }
    }

    #[test]
    fn fov_errors_and_vertical() {
        for bad in [0.0, -1.0, std::f64::consts::PI, f64::NAN] {
            assert!(matches!(
                PinholeCamera::from_fov(64, 48, FieldOfView::Vertical(bad)),
                Err(GeometryError::InvalidFieldOfView { .. })
            ));
        }
        let cam = PinholeCamera::from_fov(640, 480, FieldOfView::Vertical(1.0)).unwrap();
        assert!((cam.fy() - 240.0 / 0.5f64.tan()).abs() < 1e-9);
        assert_eq!(cam.fx(), cam.fy());
    }

    #[test]
    fn project_rejects_points_behind() {
        let cam = PinholeCamera::new(64, 48, 50.0, 50.0, 31.5, 23.5).unwrap();
        assert!(matches!(
            cam.project(DVec3::new(0.0, 0.0, -1.0)),
            Err(GeometryError::NotInFrontOfCamera { z: -1.0, .. })
        ));
        assert!(cam.project(DVec3::new(0.0, 0.0, 0.0)).is_err());
        assert!(cam.project(DVec3::new(f64::NAN, 0.0, 1.0)).is_err());
        let px = PixelPoint::new(1.0, 2.0).unwrap();
        assert!(cam.unproject(px, 0.0).is_err());
        assert!(cam.unproject(px, f64::NAN).is_err());
    }

    #[test]
    fn rescale_needs_two_pixels_per_side() {
        let cam = PinholeCamera::new(1, 48, 50.0, 50.0, 0.0, 23.5).unwrap();
        assert!(matches!(
            cam.rescaled(10, 10),
            Err(GeometryError::ImageTooSmall { width: 1, .. })
        ));
        let cam = PinholeCamera::new(64, 48, 50.0, 50.0, 31.5, 23.5).unwrap();
        assert!(cam.rescaled(64, 1).is_err());
    }

    #[test]
    fn simpler_env_preset_matches_reference() {
        let preset = CameraPreset::by_name("simpler_env_3rd_view").unwrap();
        let k = preset.camera.intrinsic_matrix();
        assert_eq!(k.x_axis.x, 623.588);
        assert_eq!(k.z_axis, DVec3::new(319.501, 239.545, 1.0));
        assert_eq!((preset.camera.width(), preset.camera.height()), (640, 480));
        let t = preset.robot_from_camera;
        assert_eq!(t.translation(), DVec3::new(0.0, -0.16, 0.36));
        let forward = t.transform_vector(DVec3::Z);
        let expected = DVec3::new(1.0, 0.553, -1.085).normalize();
        assert!(forward.angle_between(expected) < 1e-3, "{forward}");
        // Image down points mostly down in the robot frame, image right
        // stays horizontal-ish: the camera is upright, not rolled over.
        let down = t.transform_vector(DVec3::Y);
        assert!(down.z < -0.4, "{down}");
        // The optical centre ray hits the table plane in front of the robot.
        let s = -t.translation().z / forward.z;
        let hit = t.translation() + forward * s;
        assert!(hit.x > 0.2 && hit.x < 0.5, "{hit}");
    }

    #[test]
    fn unknown_preset_lists_known() {
        let err = CameraPreset::by_name("3rd_view").unwrap_err().to_string();
        assert!(
            err.contains("\"3rd_view\"") && err.contains("simpler_env_3rd_view"),
            "{err}"
        );
    }

    #[test]
    fn serde_validates() {
        let ok: PinholeCamera = serde_json::from_str(
            r#"{"width":640,"height":480,"fx":600.0,"fy":600.0,"cx":319.5,"cy":239.5}"#,
        )
        .unwrap();
        assert_eq!(ok.fy(), 600.0);
        let err = serde_json::from_str::<PinholeCamera>(
            r#"{"width":640,"height":480,"fx":-600.0,"fy":600.0,"cx":319.5,"cy":239.5}"#,
        )
        .unwrap_err();
        assert!(err.to_string().contains("fx = -600"), "{err}");
    }
}
