//! Back-projection from image space to the robot frame, the paper's
//! boundary between the learned heads and the executor:
//!
//! p~ = [u, v, 1]^T,  X_c = D(u, v) K^-1 p~,  X_r = T_r<-c X_c.
//!
//! D is the z-depth (along the optical axis). The ray uses the continuous
//! pixel (u, v) the normalized point maps to; the depth is read at the
//! nearest pixel centre (u and v rounded half away from zero), so lifting a
//! point and projecting it back returns the same (u, v).

use glam::{DVec3, Vec3};

use crate::camera::PinholeCamera;
use crate::depth::{DepthData, DepthPolicy, DepthRange, DepthSample, DepthView};
use crate::error::{GeometryError, Result};
use crate::pixel::{NormalizedPoint, PixelPoint};
use crate::transform::RigidTransform;

/// Everything [`lift_pixel`] worked out for one target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiftedPoint {
    /// X_r, metres in the robot frame.
    pub robot: DVec3,
    /// X_c, metres in the OpenCV camera frame.
    pub camera: DVec3,
    /// The continuous pixel the ray goes through.
    pub pixel: PixelPoint,
    /// The pixel (col, row) the depth was read at.
    pub depth_pixel: (u32, u32),
    pub depth: DepthSample,
}

/// Lifts a normalized image point to the robot frame.
///
/// The depth image must have the camera's size. Errors: size mismatch,
/// an invalid depth at the pixel (unless `policy` falls back to a window).
///
/// ```
/// use glam::DVec3;
/// use pvla_geometry::{lift, DepthLookup, DepthPolicy, DepthRange, DepthView, NormalizedPoint, PinholeCamera, RigidTransform};
/// let camera = PinholeCamera::new(3, 3, 2.0, 2.0, 1.0, 1.0).unwrap();
/// let depth = [2.0f32; 9];
/// let view = DepthView::metres(3, 3, &depth).unwrap();
/// let policy = DepthPolicy::new(DepthLookup::Exact, DepthRange::new(0.1, 10.0).unwrap());
/// // Camera 1 m above the robot origin, looking straight down.
/// let robot_from_camera = RigidTransform::look_at(DVec3::Z, DVec3::ZERO, DVec3::X).unwrap();
/// let centre = NormalizedPoint::new(0.5, 0.5).unwrap();
/// let p = lift(centre, &view, &camera, &robot_from_camera, &policy).unwrap();
/// assert!((p - DVec3::new(0.0, 0.0, -1.0)).length() < 1e-12);
/// ```
pub fn lift(
    point: NormalizedPoint,
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    policy: &DepthPolicy,
) -> Result<DVec3> {
    let pixel = point.to_pixel(camera.width(), camera.height())?;
    Ok(lift_pixel(pixel, depth, camera, robot_from_camera, policy)?.robot)
}

/// Lifts a continuous pixel, reporting the depth used and where it came from.
pub fn lift_pixel(
    pixel: PixelPoint,
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    policy: &DepthPolicy,
) -> Result<LiftedPoint> {
    check_sizes(depth, camera)?;
    let (col, row) = pixel.nearest_pixel(camera.width(), camera.height())?;
    let sample = depth.lookup(col, row, policy)?;
    let camera_point = camera.unproject(pixel, sample.depth_m)?;
    Ok(LiftedPoint {
        robot: robot_from_camera.transform_point(camera_point),
        camera: camera_point,
        pixel,
        depth_pixel: (col, row),
        depth: sample,
    })
}

/// A point cloud in the robot frame, f32 metres, one point per valid pixel
/// in row-major order.
#[derive(Debug, Clone, Default)]
pub struct PointCloud {
    /// Room for one point per pixel; the first `len` are the cloud. Kept at
    /// full size between calls so a reused cloud is never re-zeroed.
    storage: Vec<[f32; 3]>,
    len: usize,
    skipped: usize,
}

impl PartialEq for PointCloud {
    fn eq(&self, other: &Self) -> bool {
        self.points() == other.points() && self.skipped == other.skipped
    }
}

impl PointCloud {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn points(&self) -> &[[f32; 3]] {
        &self.storage[..self.len]
    }

    /// The points as one flat `[x0, y0, z0, x1, ...]` buffer.
    pub fn as_flat(&self) -> &[f32] {
        self.points().as_flattened()
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Pixels left out because their depth was invalid (0, NaN, infinite,
    /// negative or outside the range).
    pub fn skipped(&self) -> usize {
        self.skipped
    }

    pub fn into_points(mut self) -> Vec<[f32; 3]> {
        self.storage.truncate(self.len);
        self.storage
    }
}

/// Lifts every valid pixel of a depth image into the robot frame.
///
/// ```
/// use pvla_geometry::{lift_depth_image, DepthRange, DepthView, PinholeCamera, RigidTransform};
/// let camera = PinholeCamera::new(2, 2, 1.0, 1.0, 0.5, 0.5).unwrap();
/// let depth = [1.0f32, 0.0, f32::NAN, 2.0];
/// let view = DepthView::metres(2, 2, &depth).unwrap();
/// let cloud = lift_depth_image(&view, &camera, &RigidTransform::IDENTITY, &DepthRange::new(0.1, 5.0).unwrap()).unwrap();
/// assert_eq!((cloud.len(), cloud.skipped()), (2, 2));
/// assert_eq!(cloud.points()[1], [1.0, 1.0, 2.0]);
/// ```
pub fn lift_depth_image(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    range: &DepthRange,
) -> Result<PointCloud> {
    let mut cloud = PointCloud::new();
    lift_depth_image_into(depth, camera, robot_from_camera, range, &mut cloud)?;
    Ok(cloud)
}

/// [`lift_depth_image`] into an existing cloud, reusing its allocation
/// (the cloud is cleared first).
///
/// Speed: with R the rotation, R K^-1 [u, v, 1] = a_u R e_x + b_v R e_y + R e_z
/// with a_u = (u - cx) / fx and b_v = (v - cy) / fy, so the column terms are
/// computed once per image and the row term once per row; each pixel then
/// costs one multiply-add per axis. The arithmetic is f32 (the cloud's type);
/// depths are compared to the range in f32 as well.
pub fn lift_depth_image_into(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    range: &DepthRange,
    cloud: &mut PointCloud,
) -> Result<()> {
    check_sizes(depth, camera)?;
    let rotation = robot_from_camera.rotation_matrix();
    let (ex, ey, ez) = (
        rotation.x_axis.as_vec3(),
        rotation.y_axis.as_vec3(),
        rotation.z_axis.as_vec3(),
    );
    let translation = robot_from_camera.translation().as_vec3();
    let column_terms: Vec<Vec3> = (0..camera.width())
        .map(|u| ex * ((f64::from(u) - camera.cx()) / camera.fx()) as f32)
        .collect();
    // Valid iff lo <= d <= hi: rejects NaN (every comparison is false), 0 and
    // negatives (lo > 0), infinity (hi finite).
    let lo = if range.min_m() > 0.0 {
        range.min_m() as f32
    } else {
        f32::from_bits(1)
    };
    let hi = (range.max_m() as f32).min(f32::MAX);

    let pixels = depth.width() as usize * depth.height() as usize;
    if cloud.storage.len() < pixels {
        cloud.storage.resize(pixels, [0.0; 3]);
    }
    let frame = RowFrame {
        column_terms: &column_terms,
        ey,
        ez,
        translation,
        cy: camera.cy(),
        fy: camera.fy(),
        lo,
        hi,
    };
    let written = match depth.data() {
        DepthData::Metres(values) => frame.lift_rows(values, &mut cloud.storage, |d| d),
        DepthData::Scaled {
            values,
            metres_per_unit,
        } => {
            let scale = metres_per_unit as f32;
            frame.lift_rows(values, &mut cloud.storage, |raw| f32::from(raw) * scale)
        }
    };
    cloud.len = written;
    cloud.skipped = pixels - written;
    Ok(())
}

/// What every row of the batch lift shares.
struct RowFrame<'a> {
    /// a_u R e_x for each column u.
    column_terms: &'a [Vec3],
    /// R e_y and R e_z.
    ey: Vec3,
    ez: Vec3,
    translation: Vec3,
    cy: f64,
    fy: f64,
    /// Valid depths are lo <= d <= hi.
    lo: f32,
    hi: f32,
}

impl RowFrame<'_> {
    /// Lifts all rows of `values` into `out`, returning how many points it
    /// kept. Generic over the stored depth type so the unit conversion is
    /// fused into the loop rather than a separate pass.
    fn lift_rows<T: Copy>(
        &self,
        values: &[T],
        out: &mut [[f32; 3]],
        to_metres: impl Fn(T) -> f32,
    ) -> usize {
        let width = self.column_terms.len();
        let mut written = 0usize;
        for (row, depths) in values.chunks_exact(width).enumerate() {
            let b = ((row as f64 - self.cy) / self.fy) as f32;
            let row_term = self.ey * b + self.ez;
            // Branch-free compaction: every pixel writes its slot, and the
            // write position only moves past valid ones. This row's slots
            // are `written..written + width`, never past the pixel count.
            let slots = &mut out[written..written + width];
            let mut k = 0usize;
            for (&raw, &column_term) in depths.iter().zip(self.column_terms) {
                let d = to_metres(raw);
                slots[k] = ((column_term + row_term) * d + self.translation).to_array();
                k += usize::from(d >= self.lo && d <= self.hi);
            }
            written += k;
        }
        written
    }
}

pub(crate) fn check_sizes(depth: &DepthView<'_>, camera: &PinholeCamera) -> Result<()> {
    if depth.width() != camera.width() || depth.height() != camera.height() {
        return Err(GeometryError::DepthCameraSizeMismatch {
            depth_width: depth.width(),
            depth_height: depth.height(),
            camera_width: camera.width(),
            camera_height: camera.height(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::DepthLookup;
    use crate::error::InvalidDepthReason;

    fn setup() -> (PinholeCamera, RigidTransform, DepthPolicy) {
        let camera = PinholeCamera::new(4, 3, 3.0, 2.0, 1.5, 1.0).unwrap();
        let t = RigidTransform::from_quat_wxyz(DVec3::new(0.1, -0.2, 0.5), [0.9, 0.1, -0.3, 0.2])
            .unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, DepthRange::new(0.1, 5.0).unwrap());
        (camera, t, policy)
    }

    #[test]
    fn lift_matches_the_paper_equation() {
        let (camera, t, policy) = setup();
        let depth: Vec<f32> = (0..12).map(|i| 1.0 + i as f32 * 0.25).collect();
        let view = DepthView::metres(4, 3, &depth).unwrap();
        let p = NormalizedPoint::new(0.6, 0.4).unwrap();
        let lifted = lift_pixel(p.to_pixel(4, 3).unwrap(), &view, &camera, &t, &policy).unwrap();
        // u = 1.8 -> col 2, v = 0.8 -> row 1: depth index 6.
        assert_eq!(lifted.depth_pixel, (2, 1));
        let d = 1.0 + 6.0 * 0.25;
        let k_inv_p = camera.intrinsic_matrix().inverse() * DVec3::new(1.8, 0.8, 1.0);
        let expected = t.to_matrix().transform_point3(k_inv_p * d);
        assert!((lifted.robot - expected).length() < 1e-12);
        assert_eq!(lift(p, &view, &camera, &t, &policy).unwrap(), lifted.robot);
    }

    #[test]
    fn lift_errors() {
        let (camera, t, policy) = setup();
        let depth = [1.0f32; 12];
        let wrong = DepthView::metres(3, 4, &depth).unwrap();
        let p = NormalizedPoint::new(0.5, 0.5).unwrap();
        assert!(matches!(
            lift(p, &wrong, &camera, &t, &policy),
            Err(GeometryError::DepthCameraSizeMismatch {
                depth_width: 3,
                camera_width: 4,
                ..
            })
        ));
        let mut holes = [1.0f32; 12];
        holes[4 + 2] = 0.0;
        let view = DepthView::metres(4, 3, &holes).unwrap();
        let err = lift(
            NormalizedPoint::new(0.6, 0.4).unwrap(),
            &view,
            &camera,
            &t,
            &policy,
        )
        .unwrap_err();
        assert_eq!(
            err,
            GeometryError::InvalidDepth {
                col: 2,
                row: 1,
                reason: InvalidDepthReason::Zero
            }
        );
        let fallback = DepthPolicy::new(
            DepthLookup::exact_or_window_median(3).unwrap(),
            policy.range,
        );
        let lifted = lift_pixel(
            PixelPoint::new(1.8, 0.8).unwrap(),
            &view,
            &camera,
            &t,
            &fallback,
        )
        .unwrap();
        assert_eq!(lifted.depth.depth_m, 1.0);
        assert_eq!(lifted.depth.valid_in_window, 8);
        assert!(matches!(
            lift_pixel(
                PixelPoint::new(3.6, 0.0).unwrap(),
                &view,
                &camera,
                &t,
                &policy
            ),
            Err(GeometryError::PixelOutsideImage { col: 4, .. })
        ));
    }

    #[test]
    fn batch_agrees_with_single_point_lift_and_counts_skips() {
        let (camera, t, policy) = setup();
        let mut depth: Vec<f32> = (0..12).map(|i| 0.5 + i as f32 * 0.3).collect();
        depth[0] = 0.0;
        depth[5] = f32::NAN;
        depth[7] = 0.05; // below the range
        depth[11] = f32::INFINITY;
        let view = DepthView::metres(4, 3, &depth).unwrap();
        let cloud = lift_depth_image(&view, &camera, &t, &policy.range).unwrap();
        assert_eq!((cloud.len(), cloud.skipped()), (8, 4));
        assert_eq!(cloud.as_flat().len(), 24);
        let mut points = cloud.points().iter();
        for row in 0..3 {
            for col in 0..4 {
                let px = PixelPoint::new(f64::from(col), f64::from(row)).unwrap();
                if let Ok(single) = lift_pixel(px, &view, &camera, &t, &policy) {
                    let batch = DVec3::from(points.next().unwrap().map(f64::from));
                    assert!(
                        (batch - single.robot).length() < 1e-5,
                        "{batch} vs {}",
                        single.robot
                    );
                }
            }
        }
        assert!(points.next().is_none());
    }

    #[test]
    fn batch_millimetres_and_reuse() {
        let (camera, t, policy) = setup();
        let mm: Vec<u16> = (0..12).map(|i| i * 400).collect();
        let view = DepthView::millimetres(4, 3, &mm).unwrap();
        let mut cloud = PointCloud::new();
        lift_depth_image_into(&view, &camera, &t, &policy.range, &mut cloud).unwrap();
        // 0 mm is invalid; the rest (0.4 .. 4.4 m) are in range.
        assert_eq!((cloud.len(), cloud.skipped()), (11, 1));
        let first = t.transform_point(
            camera
                .unproject(PixelPoint::new(1.0, 0.0).unwrap(), 0.4)
                .unwrap(),
        );
        assert!((DVec3::from(cloud.points()[0].map(f64::from)) - first).length() < 1e-5);
        lift_depth_image_into(
            &view,
            &camera,
            &t,
            &DepthRange::new(1.0, 1.9).unwrap(),
            &mut cloud,
        )
        .unwrap();
        assert_eq!((cloud.len(), cloud.skipped()), (2, 10));
        let wrong = DepthView::millimetres(2, 6, &mm).unwrap();
        assert!(lift_depth_image(&wrong, &camera, &t, &policy.range).is_err());
    }
}
