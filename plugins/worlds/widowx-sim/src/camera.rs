//! The world's camera: SimplerEnv's Bridge `3rd_view_camera`
//! ([`CameraPreset::simpler_env_3rd_view`]) at the configured resolution.
//!
//! The simulator has no camera model of its own: it renders, labels and
//! reports with [`PosedCamera`], rescaled by the one rule of
//! [`pvla_geometry::PinholeCamera::rescaled`], the same rule the geometry
//! wrapper lifts with. So a normalized point means the same ray in a
//! rendered image, in a training label and in a lifted target, at every
//! resolution.

use pvla_geometry::{CameraPreset, PosedCamera};

use crate::SimError;

/// Smallest and largest image side the renderer accepts.
const SIDE_RANGE: std::ops::RangeInclusive<u32> = 8..=8192;

/// SimplerEnv's third-view camera at `width` x `height`.
pub fn simpler_camera(width: u32, height: u32) -> Result<PosedCamera, SimError> {
    if !SIDE_RANGE.contains(&width) || !SIDE_RANGE.contains(&height) {
        return Err(SimError::InvalidArgument(format!(
            "image size {width}x{height} is outside {}..={} per side",
            SIDE_RANGE.start(),
            SIDE_RANGE.end()
        )));
    }
    let native = CameraPreset::simpler_env_3rd_view().posed();
    if (width, height) == (native.width(), native.height()) {
        return Ok(native);
    }
    native
        .rescaled(width, height)
        .map_err(|e| SimError::InvalidArgument(format!("camera at {width}x{height}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// The optical axis is SimplerEnv's look direction [1, 0.553, -1.085].
    #[test]
    fn optical_axis_is_the_simpler_look_direction() {
        let cam = simpler_camera(640, 480).unwrap();
        let forward = cam.robot_from_camera.transform_vector(DVec3::Z);
        let expected = DVec3::new(1.0, 0.553, -1.085).normalize();
        assert!(forward.dot(expected) > 0.99995, "forward {forward}");
        let right = cam.robot_from_camera.transform_vector(DVec3::X);
        let down = cam.robot_from_camera.transform_vector(DVec3::Y);
        assert!(right.z.abs() < 0.05, "right {right}");
        assert!(down.z < 0.0, "down {down}");
    }

    /// A point's normalized image position does not depend on the resolution.
    #[test]
    fn normalized_projection_is_resolution_independent() {
        let p = DVec3::new(0.25, -0.05, 0.02);
        let full = simpler_camera(640, 480)
            .unwrap()
            .project_normalized(p)
            .unwrap();
        for (w, h) in [(320, 240), (128, 96), (100, 77)] {
            let small = simpler_camera(w, h).unwrap().project_normalized(p).unwrap();
            assert!((full[0] - small[0]).abs() < 1e-9 && (full[1] - small[1]).abs() < 1e-9);
        }
        assert!(simpler_camera(4, 4).is_err());
        assert!(simpler_camera(640, 9000).is_err());
    }

    #[test]
    fn projection_round_trips() {
        let cam = simpler_camera(640, 480).unwrap();
        let p = DVec3::new(0.3, 0.05, 0.01);
        let (pixel, z) = cam.project(p).unwrap();
        assert!((cam.back_project(pixel, z).unwrap() - p).length() < 1e-9);
        assert!((0.0..640.0).contains(&pixel.u()) && (0.0..480.0).contains(&pixel.v()));
    }
}
