//! Properties of the projection math, written with the strategies the crate
//! exports (feature `proptest`), the way a user of the crate would.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use proptest::prelude::*;
use pvla_geometry::strategies::{
    camera, correspondences, depth_m, normalized_point, rigid_transform,
};
use pvla_geometry::{
    DepthLookup, DepthPolicy, DepthRange, DepthView, HeatmapPeak, NormalizedPoint, PixelPoint,
    RigidTransform, calibrate_robot_from_camera, lift, lift_depth_image, lift_pixel,
};

/// Pixel tolerance scaled to the magnitudes involved (f64 round-off only).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

fn transforms_close(a: &RigidTransform, b: &RigidTransform, tolerance: f64) -> bool {
    a.abs_diff_eq(b, tolerance)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// 1. project(unproject(u, v, d)) == (u, v).
    #[test]
    fn project_inverts_unproject(cam in camera(), p in normalized_point(), d in depth_m()) {
        let px = p.to_pixel(cam.width(), cam.height()).unwrap();
        let point = cam.unproject(px, d).unwrap();
        prop_assert!(close(point.z, d));
        let back = cam.project(point).unwrap();
        prop_assert!(close(back.u(), px.u()) && close(back.v(), px.v()), "{px:?} -> {back:?}");
    }

    /// 2. Lifting a point and projecting it back lands on the same pixel.
    #[test]
    fn lift_then_project_lands_on_the_same_pixel(
        cam in camera(),
        p in normalized_point(),
        d in depth_m(),
        robot_from_camera in rigid_transform(),
    ) {
        let (w, h) = (cam.width(), cam.height());
        let depth = vec![d as f32; w as usize * h as usize];
        let view = DepthView::metres(w, h, &depth).unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, DepthRange::new(0.05, 20.0).unwrap());
        let robot = lift(p, &view, &cam, &robot_from_camera, &policy).unwrap();
        let camera_point = robot_from_camera.inverse().transform_point(robot);
        let back = cam.project(camera_point).unwrap();
        let px = p.to_pixel(w, h).unwrap();
        prop_assert!((back.u() - px.u()).abs() < 1e-6 && (back.v() - px.v()).abs() < 1e-6,
            "{px:?} -> {back:?}");
        prop_assert_eq!(back.nearest_pixel(w, h).unwrap(), px.nearest_pixel(w, h).unwrap());
    }

    /// 3. T * T^-1 == I == T^-1 * T.
    #[test]
    fn transform_times_inverse_is_identity(t in rigid_transform(), p in prop::array::uniform3(-5.0f64..5.0)) {
        let p = DVec3::from_array(p);
        for product in [t * t.inverse(), t.inverse() * t] {
            prop_assert!(transforms_close(&product, &RigidTransform::IDENTITY, 1e-12), "{product:?}");
            prop_assert!((product.transform_point(p) - p).length() < 1e-12);
        }
    }

    /// 4. Composition is associative, and composing then applying equals
    /// applying in turn.
    #[test]
    fn composition_is_associative(
        a in rigid_transform(),
        b in rigid_transform(),
        c in rigid_transform(),
        p in prop::array::uniform3(-5.0f64..5.0),
    ) {
        let p = DVec3::from_array(p);
        let left = (a * b) * c;
        let right = a * (b * c);
        prop_assert!(transforms_close(&left, &right, 1e-12));
        let stepwise = a.transform_point(b.transform_point(c.transform_point(p)));
        prop_assert!((left.transform_point(p) - stepwise).length() < 1e-12);
    }

    /// 5. Calibration recovers a random transform from noiseless
    /// correspondences.
    #[test]
    fn calibration_recovers_the_transform((truth, pairs) in correspondences()) {
        let cal = calibrate_robot_from_camera(&pairs).unwrap();
        let found = cal.robot_from_camera;
        prop_assert!((found.translation() - truth.translation()).length() < 1e-6,
            "translation {} vs {}", found.translation(), truth.translation());
        prop_assert!(found.rotation_angle_to(&truth) < 1e-6);
        prop_assert!(cal.rms_residual_m < 1e-6);
    }

    /// 6. Calibration does not depend on the order of the correspondences.
    #[test]
    fn calibration_ignores_order(
        (pairs, shuffled) in correspondences()
            .prop_flat_map(|(_, pairs)| (Just(pairs.clone()), Just(pairs).prop_shuffle()))
    ) {
        let a = calibrate_robot_from_camera(&pairs).unwrap();
        let b = calibrate_robot_from_camera(&shuffled).unwrap();
        prop_assert!(transforms_close(&a.robot_from_camera, &b.robot_from_camera, 1e-9));
        prop_assert!((a.rms_residual_m - b.rms_residual_m).abs() < 1e-9);
    }

    /// 7. The corners (0, 0) and (1, 1) go exactly to (0, 0) and (W-1, H-1),
    /// and back.
    #[test]
    fn corners_map_exactly(w in 1u32..=100_000, h in 1u32..=100_000) {
        let origin = NormalizedPoint::new(0.0, 0.0).unwrap().to_pixel(w, h).unwrap();
        let far = NormalizedPoint::new(1.0, 1.0).unwrap().to_pixel(w, h).unwrap();
        prop_assert_eq!((origin.u(), origin.v()), (0.0, 0.0));
        prop_assert_eq!((far.u(), far.v()), (f64::from(w - 1), f64::from(h - 1)));
        if w >= 2 && h >= 2 {
            let back = far.to_normalized(w, h).unwrap();
            prop_assert_eq!((back.x(), back.y()), (1.0, 1.0));
        }
    }

    /// 8. Rescaling a camera commutes with projection: a 3D point has the
    /// same normalized image coordinates in both cameras.
    #[test]
    fn rescaling_commutes_with_projection(
        cam in camera(),
        new_w in 2u32..=2000,
        new_h in 2u32..=2000,
        p in normalized_point(),
        d in depth_m(),
    ) {
        let scaled = cam.rescaled(new_w, new_h).unwrap();
        let point = cam.unproject(p.to_pixel(cam.width(), cam.height()).unwrap(), d).unwrap();
        // Compared as u / (W - 1) without the [0, 1] check: round-off can put
        // a corner point a hair outside the image.
        let normalized = |px: PixelPoint, w: u32, h: u32| {
            (px.u() / f64::from(w - 1), px.v() / f64::from(h - 1))
        };
        let a = normalized(cam.project(point).unwrap(), cam.width(), cam.height());
        let b = normalized(scaled.project(point).unwrap(), new_w, new_h);
        prop_assert!(close(a.0, b.0) && close(a.1, b.1), "{a:?} vs {b:?}");
        prop_assert!(close(a.0, p.x()) && close(a.1, p.y()));
        // And back: rescaling to the original size restores K.
        let restored = scaled.rescaled(cam.width(), cam.height()).unwrap();
        prop_assert!(close(restored.fx(), cam.fx()) && close(restored.cx(), cam.cx()));
        prop_assert!(close(restored.fy(), cam.fy()) && close(restored.cy(), cam.cy()));
    }

    /// 9. Normalized -> pixel -> normalized is the identity (sides >= 2).
    #[test]
    fn normalized_pixel_round_trip(p in normalized_point(), w in 2u32..=5000, h in 2u32..=5000) {
        let back = p.to_pixel(w, h).unwrap().to_normalized(w, h).unwrap();
        prop_assert!(close(back.x(), p.x()) && close(back.y(), p.y()));
    }

    /// 10. The heatmap peak is the first maximal cell in row-major order,
    /// and its normalized position maps back to that cell.
    #[test]
    fn heatmap_peak_is_first_maximum(
        (w, h, logits) in (2u32..=64, 2u32..=64).prop_flat_map(|(w, h)| {
            // Few distinct values, so ties are common.
            (Just(w), Just(h), prop::collection::vec(0u8..4, (w * h) as usize))
        })
    ) {
        let logits: Vec<f32> = logits.into_iter().map(f32::from).collect();
        let peak = HeatmapPeak::find(&logits, w, h).unwrap();
        let max = logits.iter().copied().fold(f32::MIN, f32::max);
        let first = logits.iter().position(|&l| l == max).unwrap();
        prop_assert_eq!(peak.row as usize * w as usize + peak.col as usize, first);
        let cell = peak.normalized().unwrap().to_pixel(w, h).unwrap().nearest_pixel(w, h).unwrap();
        prop_assert_eq!(cell, (peak.col, peak.row));
    }

    /// 11. 4x4 matrices and both quaternion orders round-trip.
    #[test]
    fn matrix_and_quaternion_round_trips(t in rigid_transform()) {
        let from_matrix = RigidTransform::from_matrix(t.to_matrix()).unwrap();
        prop_assert!(transforms_close(&from_matrix, &t, 1e-12));
        let wxyz = RigidTransform::from_quat_wxyz(t.translation(), t.to_quat_wxyz()).unwrap();
        let xyzw = RigidTransform::from_quat_xyzw(t.translation(), t.to_quat_xyzw()).unwrap();
        prop_assert!(transforms_close(&wxyz, &t, 1e-12) && transforms_close(&xyzw, &t, 1e-12));
        let [w, x, y, z] = t.to_quat_wxyz();
        prop_assert_eq!([x, y, z, w], t.to_quat_xyzw());
    }

    /// 12. The batch lift gives the same points as lifting each pixel alone,
    /// and counts the invalid ones.
    #[test]
    fn batch_lift_agrees_with_single_lifts(
        t in rigid_transform(),
        (cam, depth) in (2u32..=24, 2u32..=24).prop_flat_map(|(w, h)| {
            let cam = pvla_geometry::PinholeCamera::new(
                w, h, 1.2 * f64::from(w), 1.2 * f64::from(w),
                f64::from(w - 1) / 2.0, f64::from(h - 1) / 2.0,
            ).unwrap();
            // Readings in tenths of a millimetre: proptest 1.12's f32 range
            // sampler can trip its own assertion on some seeds.
            let tenth_mm = |lo: u32, hi: u32| (lo..hi).prop_map(|t| t as f32 * 1e-4);
            let reading = prop_oneof![
                4 => tenth_mm(2_000, 50_000),
                1 => Just(0.0f32),
                1 => Just(f32::NAN),
                1 => tenth_mm(60_000, 90_000),
            ];
            (Just(cam), prop::collection::vec(reading, (w * h) as usize))
        }),
    ) {
        let view = DepthView::metres(cam.width(), cam.height(), &depth).unwrap();
        let policy = DepthPolicy::new(DepthLookup::Exact, DepthRange::new(0.1, 5.5).unwrap());
        let cloud = lift_depth_image(&view, &cam, &t, &policy.range).unwrap();
        let mut points = cloud.points().iter();
        let mut skipped = 0;
        for row in 0..cam.height() {
            for col in 0..cam.width() {
                let px = PixelPoint::new(f64::from(col), f64::from(row)).unwrap();
                match lift_pixel(px, &view, &cam, &t, &policy) {
                    Ok(single) => {
                        let batch = DVec3::from(points.next().unwrap().map(f64::from));
                        prop_assert!((batch - single.robot).length() < 1e-5 * (1.0 + single.robot.length()));
                    }
                    Err(_) => skipped += 1,
                }
            }
        }
        prop_assert!(points.next().is_none());
        prop_assert_eq!(cloud.skipped(), skipped);
    }
}
