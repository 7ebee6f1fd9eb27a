//! Extrinsic calibration: the rigid transform T_r<-c that best maps
//! camera-frame points onto their robot-frame counterparts, in the
//! least-squares sense (Kabsch / Umeyama without scale).
//!
//! With centroids c̄, r̄ and the cross-covariance H = Σ (c_i - c̄)(r_i - r̄)^T
//! = U S V^T (faer's SVD), R = V diag(1, 1, d) U^T with d = sign det(V U^T),
//! which keeps R a proper rotation even when the best orthogonal fit would be
//! a reflection (noisy or planar input); t = r̄ - R c̄.

use faer::Mat;
use glam::{DMat3, DQuat, DVec3};

use crate::error::{GeometryError, Result};
use crate::transform::RigidTransform;

/// Spread ratio (second over first principal standard deviation) below which
/// a point set counts as collinear.
pub const COLLINEAR_RATIO: f64 = 1e-6;

/// The same physical point seen in both frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointCorrespondence {
    /// Metres, OpenCV camera frame.
    pub camera: DVec3,
    /// Metres, robot frame.
    pub robot: DVec3,
}

/// The result of a calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub robot_from_camera: RigidTransform,
    /// sqrt(mean |T c_i - r_i|^2), metres.
    pub rms_residual_m: f64,
}

/// T_r<-c from at least 3 non-collinear correspondences.
///
/// Errors: fewer than 3, a non-finite coordinate (naming the index and the
/// side), or either side's points coincident or collinear.
///
/// ```
/// use glam::DVec3;
/// use pvla_geometry::{calibrate_robot_from_camera, PointCorrespondence, RigidTransform};
/// let truth = RigidTransform::from_quat_wxyz(DVec3::new(0.0, -0.16, 0.36), [0.9, -0.1, 0.36, 0.23]).unwrap();
/// let pairs: Vec<_> = [DVec3::X, DVec3::Y, DVec3::Z, DVec3::ONE]
///     .into_iter()
///     .map(|camera| PointCorrespondence { camera, robot: truth.transform_point(camera) })
///     .collect();
/// let cal = calibrate_robot_from_camera(&pairs).unwrap();
/// assert!(cal.robot_from_camera.abs_diff_eq(&truth, 1e-9));
/// assert!(cal.rms_residual_m < 1e-9);
/// ```
pub fn calibrate_robot_from_camera(pairs: &[PointCorrespondence]) -> Result<Calibration> {
    if pairs.len() < 3 {
        return Err(GeometryError::TooFewCorrespondences { count: pairs.len() });
    }
    for (index, pair) in pairs.iter().enumerate() {
        for (side, point) in [("camera", pair.camera), ("robot", pair.robot)] {
            if !point.is_finite() {
                return Err(GeometryError::NonFiniteCorrespondence {
                    index,
                    side,
                    point: point.to_array(),
                });
            }
        }
    }
    let n = pairs.len() as f64;
    let camera_centroid = pairs.iter().map(|p| p.camera).sum::<DVec3>() / n;
    let robot_centroid = pairs.iter().map(|p| p.robot).sum::<DVec3>() / n;
    check_spread("camera", pairs.iter().map(|p| p.camera - camera_centroid))?;
    check_spread("robot", pairs.iter().map(|p| p.robot - robot_centroid))?;

    let cross = outer_sum(
        pairs
            .iter()
            .map(|p| (p.camera - camera_centroid, p.robot - robot_centroid)),
    );
    let svd = cross.svd().map_err(|_| GeometryError::SvdNoConvergence)?;
    let u = to_dmat3(svd.U());
    let v = to_dmat3(svd.V());
    let d = (v * u.transpose()).determinant().signum();
    let rotation = v * DMat3::from_diagonal(DVec3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = DQuat::from_mat3(&rotation);
    let translation = robot_centroid - rotation * camera_centroid;
    let robot_from_camera = RigidTransform::new(rotation, translation)?;

    let squared: f64 = pairs
        .iter()
        .map(|p| (robot_from_camera.transform_point(p.camera) - p.robot).length_squared())
        .sum();
    Ok(Calibration {
        robot_from_camera,
        rms_residual_m: (squared / n).sqrt(),
    })
}

/// Σ a_i b_i^T as a faer matrix.
fn outer_sum(pairs: impl Iterator<Item = (DVec3, DVec3)>) -> Mat<f64> {
    let mut m = Mat::<f64>::zeros(3, 3);
    for (a, b) in pairs {
        let (a, b) = (a.to_array(), b.to_array());
        for i in 0..3 {
            for j in 0..3 {
                m[(i, j)] += a[i] * b[j];
            }
        }
    }
    m
}

fn to_dmat3(m: faer::MatRef<'_, f64>) -> DMat3 {
    DMat3::from_cols_array_2d(&[
        [m[(0, 0)], m[(1, 0)], m[(2, 0)]],
        [m[(0, 1)], m[(1, 1)], m[(2, 1)]],
        [m[(0, 2)], m[(1, 2)], m[(2, 2)]],
    ])
}

/// Rejects centred point sets that are all one point or lie on a line: the
/// singular values of their scatter are the squared principal spreads.
fn check_spread(side: &'static str, centred: impl Iterator<Item = DVec3> + Clone) -> Result<()> {
    let scatter = outer_sum(centred.map(|p| (p, p)));
    let svd = scatter.svd().map_err(|_| GeometryError::SvdNoConvergence)?;
    let s = svd.S().column_vector();
    let (first, second) = (s[0].max(0.0).sqrt(), s[1].max(0.0).sqrt());
    if first == 0.0 {
        return Err(GeometryError::DegenerateCorrespondences {
            side,
            what: "all points coincide",
            ratio: 0.0,
        });
    }
    let ratio = second / first;
    if ratio < COLLINEAR_RATIO {
        return Err(GeometryError::DegenerateCorrespondences {
            side,
            what: "the points are collinear",
            ratio,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> RigidTransform {
        RigidTransform::from_quat_wxyz(DVec3::new(0.3, -0.1, 0.8), [0.2, 0.7, -0.4, 0.5]).unwrap()
    }

    fn pairs(points: &[DVec3]) -> Vec<PointCorrespondence> {
        points
            .iter()
            .map(|&camera| PointCorrespondence {
                camera,
                robot: truth().transform_point(camera),
            })
            .collect()
    }

    #[test]
    fn too_few() {
        let err = calibrate_robot_from_camera(&pairs(&[DVec3::X, DVec3::Y])).unwrap_err();
        assert_eq!(err, GeometryError::TooFewCorrespondences { count: 2 });
        assert!(err.to_string().contains("got 2"));
    }

    #[test]
    fn non_finite_names_index_and_side() {
        let mut p = pairs(&[DVec3::X, DVec3::Y, DVec3::Z, DVec3::ONE]);
        p[2].robot.y = f64::NAN;
        let err = calibrate_robot_from_camera(&p).unwrap_err();
        assert!(matches!(
            err,
            GeometryError::NonFiniteCorrespondence {
                index: 2,
                side: "robot",
                ..
            }
        ));
        assert!(err.to_string().contains("correspondence 2"), "{err}");
    }

    #[test]
    fn collinear_and_coincident() {
        let line = [DVec3::ZERO, DVec3::X, DVec3::X * 2.0, DVec3::X * 5.0];
        let err = calibrate_robot_from_camera(&pairs(&line)).unwrap_err();
        assert!(
            matches!(err, GeometryError::DegenerateCorrespondences { side: "camera", what, .. } if what.contains("collinear")),
            "{err}"
        );
        let same = [DVec3::ONE; 3];
        let err = calibrate_robot_from_camera(&pairs(&same)).unwrap_err();
        assert!(err.to_string().contains("coincide"), "{err}");
        // Camera side fine, robot side collapsed onto a line.
        let mut p = pairs(&[DVec3::X, DVec3::Y, DVec3::Z]);
        for (i, pair) in p.iter_mut().enumerate() {
            pair.robot = DVec3::new(i as f64, 0.0, 0.0);
        }
        let err = calibrate_robot_from_camera(&p).unwrap_err();
        assert!(matches!(
            err,
            GeometryError::DegenerateCorrespondences { side: "robot", .. }
        ));
    }

    #[test]
    fn three_points_and_reflection_safety() {
        let cal = calibrate_robot_from_camera(&pairs(&[DVec3::X, DVec3::Y, DVec3::ZERO])).unwrap();
        assert!(cal.robot_from_camera.abs_diff_eq(&truth(), 1e-9));
        // Mirror-image robot points: the best orthogonal map is a reflection;
        // the result must still be a proper rotation, with a large residual.
        let cam = [DVec3::X, DVec3::Y, DVec3::Z, DVec3::ZERO];
        let mirrored: Vec<_> = cam
            .iter()
            .map(|&c| PointCorrespondence {
                camera: c,
                robot: DVec3::new(c.x, c.y, -c.z),
            })
            .collect();
        let cal = calibrate_robot_from_camera(&mirrored).unwrap();
        assert!(cal.robot_from_camera.rotation_matrix().determinant() > 0.99);
        assert!(cal.rms_residual_m > 0.1, "{}", cal.rms_residual_m);
    }

    #[test]
    fn noisy_residual_is_reported() {
        let cam = [DVec3::X, DVec3::Y, DVec3::Z, DVec3::ZERO, DVec3::ONE];
        let mut p = pairs(&cam);
        p[0].robot.x += 0.01;
        let cal = calibrate_robot_from_camera(&p).unwrap();
        assert!(
            cal.rms_residual_m > 1e-3 && cal.rms_residual_m < 0.01,
            "{}",
            cal.rms_residual_m
        );
    }
}
