//! Properties of `compute_grasp` on synthetic tabletop depth images rendered
//! with `strategies::render_tabletop_depth`: a SimplerEnv-like camera at
//! robot (0, -0.16, 0.36) looking down ~45 degrees at a table, one box on it.
#![allow(clippy::unwrap_used)]

use std::f64::consts::PI;

use glam::DVec3;
use proptest::prelude::*;
use pvla_geometry::strategies::{SceneBox, render_tabletop_depth};
use pvla_geometry::{
    DepthView, GeometryError, GraspHeatmap, GraspOptions, GraspPose, GraspTarget, NormalizedPoint,
    PinholeCamera, RigidTransform, compact_top_centre, compute_grasp, footprint_top_centre,
};

/// Tolerances the clean-image properties assert (640x480).
const YAW_TOL_RAD: f64 = 8.0 * PI / 180.0;
const CENTRE_TOL_M: f64 = 0.004;
const HEIGHT_TOL_M: f64 = 0.003;
const WIDTH_TOL_M: f64 = 0.003;
const SUPPORT_TOL_M: f64 = 0.002;

fn camera_640() -> PinholeCamera {
    PinholeCamera::new(640, 480, 623.588, 623.588, 319.501, 239.545).unwrap()
}

fn camera_160() -> PinholeCamera {
    camera_640().rescaled(160, 120).unwrap()
}

/// Optical z along (1, 0.553, -1.085), optical x horizontal to the right,
/// y down.
fn robot_from_camera() -> RigidTransform {
    let eye = DVec3::new(0.0, -0.16, 0.36);
    RigidTransform::look_at(eye, eye + DVec3::new(1.0, 0.553, -1.085), DVec3::Z).unwrap()
}

/// The normalized image point of a robot-frame point, if it is in the image.
fn image_point(camera: &PinholeCamera, t: &RigidTransform, p: DVec3) -> Option<NormalizedPoint> {
    let px = camera.project(t.inverse().transform_point(p)).ok()?;
    px.to_normalized(camera.width(), camera.height()).ok()
}

/// The box's narrow (closing) and long axes.
fn narrow_and_long(b: &SceneBox) -> (DVec3, DVec3, f64) {
    if b.size.x < b.size.y {
        (b.x_axis(), b.y_axis(), b.size.x)
    } else {
        (b.y_axis(), b.x_axis(), b.size.y)
    }
}

/// Angle between two horizontal axes, modulo pi.
fn axis_error(a: DVec3, b: DVec3) -> f64 {
    a.dot(b).abs().min(1.0).acos()
}

/// A 64-bit SplitMix generator: reproducible noise from a proptest seed.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Box-Muller.
    fn gaussian(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
}

/// Adds N(0, sigma) to every reading and drops a fraction of them (0).
fn corrupt(depth: &mut [f32], sigma_m: f64, drop: f64, seed: u64) {
    let mut rng = SplitMix(seed);
    for d in depth.iter_mut() {
        if *d > 0.0 {
            *d += (sigma_m * rng.gaussian()) as f32;
        }
        if rng.uniform() < drop {
            *d = 0.0;
        }
    }
}

/// Boxes as the task describes them: sides x 1.5-6 cm, y 1-5 cm differing by
/// at least 30 %, 1-6 cm high, anywhere in x 0.2-0.4, y -0.1-0.2, any yaw.
fn graspable_box(table_z: f64) -> impl Strategy<Value = SceneBox> {
    (
        0.015f64..0.06,
        0.01f64..0.05,
        0.01f64..0.06,
        0.2f64..0.4,
        -0.1f64..0.2,
        -PI..PI,
    )
        .prop_filter("sides must differ by 30 %", |(sx, sy, ..)| {
            (sx - sy).abs() >= 0.3 * sx.max(*sy)
        })
        .prop_map(move |(sx, sy, sz, x, y, yaw)| {
            SceneBox::on_table(table_z, x, y, yaw, DVec3::new(sx, sy, sz))
        })
}

fn grasp_at(
    camera: &PinholeCamera,
    depth: &[f32],
    point: NormalizedPoint,
    options: &GraspOptions,
) -> Result<GraspPose, GeometryError> {
    let view = DepthView::metres(camera.width(), camera.height(), depth).unwrap();
    compute_grasp(
        &view,
        camera,
        &robot_from_camera(),
        &GraspTarget::new(point),
        options,
    )
}

struct Tolerances {
    yaw: f64,
    centre: f64,
    height: f64,
    width: f64,
    support: f64,
}

const CLEAN: Tolerances = Tolerances {
    yaw: YAW_TOL_RAD,
    centre: CENTRE_TOL_M,
    height: HEIGHT_TOL_M,
    width: WIDTH_TOL_M,
    support: SUPPORT_TOL_M,
};

/// Asserts the grasp of `b` (on a table at `table_z`) targeted at `target`.
fn check_grasp(
    grasp: &GraspPose,
    b: &SceneBox,
    table_z: f64,
    target: DVec3,
    tol: &Tolerances,
) -> Result<(), TestCaseError> {
    let (narrow, long, width) = narrow_and_long(b);
    let yaw_error = axis_error(grasp.closing_axis, narrow);
    prop_assert!(
        yaw_error <= tol.yaw,
        "yaw off by {:.1} deg: {grasp:?}",
        yaw_error.to_degrees()
    );
    prop_assert!(grasp.yaw_rad > -PI / 2.0 && grasp.yaw_rad <= PI / 2.0);
    let closing = DVec3::new(-grasp.yaw_rad.sin(), grasp.yaw_rad.cos(), 0.0);
    prop_assert!((closing - grasp.closing_axis).length() < 1e-12);
    // Centred across the jaws, where the target is along the part; at the
    // middle along it too when the box is compact (its diagonal within the
    // 5 cm of `compact_extent_m`). The robust widest extent reads a diagonal
    // up to 14 % short (`compact_top`), and the 15-degree directions and the
    // camera's view blur it by a few millimetres more: a diagonal from 3 mm
    // under the limit to 15 % (plus 3 mm) over it may go either way.
    let off_centre = (grasp.position - b.centre).dot(narrow);
    prop_assert!(
        off_centre.abs() <= tol.centre,
        "pinch {off_centre:.4} m off the centre line: {grasp:?}"
    );
    let diagonal = b.size.x.hypot(b.size.y);
    let compact = GraspOptions::default().compact_extent_m;
    let from_target = (grasp.position - target).dot(long);
    let from_middle = (grasp.position - b.centre).dot(long);
    let along = if diagonal < compact - 0.003 {
        from_middle
    } else if diagonal > (compact + 0.003) / 0.85 {
        from_target
    } else if from_middle.abs() < from_target.abs() {
        from_middle
    } else {
        from_target
    };
    prop_assert!(
        along.abs() <= 2.0 * tol.centre,
        "pinch {along:.4} m along the part from where it belongs (diagonal {diagonal:.3} m): {grasp:?}"
    );
    prop_assert!(
        (grasp.support_z_m - table_z).abs() <= tol.support,
        "{grasp:?}"
    );
    let top = table_z + b.size.z;
    prop_assert!((grasp.top_z_m - top).abs() <= tol.height, "top: {grasp:?}");
    let half = table_z + b.size.z / 2.0;
    prop_assert!(
        (grasp.position.z - half).abs() <= tol.height,
        "grasp height: {grasp:?}"
    );
    prop_assert!(
        (grasp.object_width_m - width).abs() <= tol.width,
        "width {} vs {width}: {grasp:?}",
        grasp.object_width_m
    );
    let expected_opening = (grasp.object_width_m + 0.012).min(0.052);
    prop_assert!((grasp.opening_m - expected_opening).abs() < 1e-12);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// 1. Target at the top-face centre: the jaws close across the narrow side.
    #[test]
    fn closes_across_the_narrow_side(b in graspable_box(0.0)) {
        let camera = camera_640();
        let t = robot_from_camera();
        let target = b.top_centre();
        let point = image_point(&camera, &t, target);
        prop_assume!(point.is_some());
        let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
        let grasp = grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()).unwrap();
        check_grasp(&grasp, &b, 0.0, target, &CLEAN)?;
    }

    /// 1b. The same at 160x120, boxes at least 2.5 cm long, looser by the
    /// 4x coarser pixels (~3-4 mm on the table). The yaw bound is wide
    /// because a box whose sides differ by only 30 % covers some 5 x 8
    /// pixels here: over 20 000 such boxes the yaw error was 1.5 deg at the
    /// median, 9.8 at p99, 14.3 at p99.9 and 21.8 at worst (all of the tail
    /// at 1.7-2.4 cm x 2.5-3.5 cm); the other bounds never bind.
    #[test]
    fn closes_across_the_narrow_side_at_160x120(
        b in graspable_box(0.0).prop_filter("long enough for 160x120", |b| b.size.x.max(b.size.y) >= 0.025),
    ) {
        let camera = camera_160();
        let t = robot_from_camera();
        let target = b.top_centre();
        let point = image_point(&camera, &t, target);
        prop_assume!(point.is_some());
        let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
        let grasp = grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()).unwrap();
        let coarse = Tolerances { yaw: 25f64.to_radians(), centre: 0.006, height: 0.006, width: 0.008, support: 0.003 };
        check_grasp(&grasp, &b, 0.0, target, &coarse)?;
    }

    /// 2. A target off-centre across the narrow side: the pinch is centred.
    #[test]
    fn off_centre_target_is_centred(b in graspable_box(0.0), across in -0.6f64..0.6, along in -0.6f64..0.6) {
        let camera = camera_640();
        let t = robot_from_camera();
        let (narrow, long, width) = narrow_and_long(&b);
        let length = b.size.x.max(b.size.y);
        let target = b.top_centre() + narrow * (across * width / 2.0) + long * (along * length / 2.0);
        let point = image_point(&camera, &t, target);
        prop_assume!(point.is_some());
        let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
        let grasp = grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()).unwrap();
        check_grasp(&grasp, &b, 0.0, target, &CLEAN)?;
    }

    /// 4. Gaussian depth noise (1 mm) and 10 % dropped pixels.
    #[test]
    fn survives_noise_and_holes(b in graspable_box(0.0), seed in any::<u64>()) {
        let camera = camera_640();
        let t = robot_from_camera();
        let target = b.top_centre();
        let point = image_point(&camera, &t, target);
        prop_assume!(point.is_some());
        let mut depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
        corrupt(&mut depth, 0.001, 0.1, seed);
        let grasp = grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()).unwrap();
        let noisy = Tolerances { yaw: 12f64.to_radians(), centre: 0.005, height: 0.005, width: 0.005, support: 0.002 };
        check_grasp(&grasp, &b, 0.0, target, &noisy)?;
    }

    /// 6. A table at another height: the support is estimated, not assumed.
    #[test]
    fn estimates_the_table_height(table_z in prop_oneof![Just(-0.02), Just(0.03), -0.03f64..0.04], b in graspable_box(0.0)) {
        let b = SceneBox::on_table(table_z, b.centre.x, b.centre.y, b.yaw_rad, b.size);
        let camera = camera_640();
        let t = robot_from_camera();
        let target = b.top_centre();
        let point = image_point(&camera, &t, target);
        prop_assume!(point.is_some());
        let depth = render_tabletop_depth(&camera, &t, table_z, &[b]);
        let grasp = grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()).unwrap();
        check_grasp(&grasp, &b, table_z, target, &CLEAN)?;
    }

    /// 5. A point on the empty table is an error naming the pixel and heights.
    #[test]
    fn empty_table_is_an_error(x in 0.2f64..0.4, y in -0.1f64..0.2, table_z in -0.03f64..0.04) {
        let camera = camera_640();
        let t = robot_from_camera();
        let point = image_point(&camera, &t, DVec3::new(x, y, table_z));
        prop_assume!(point.is_some());
        let depth = render_tabletop_depth(&camera, &t, table_z, &[]);
        match grasp_at(&camera, &depth, point.unwrap(), &GraspOptions::default()) {
            Err(GeometryError::NoObjectAtGraspPoint { support_z_m, highest_nearby_m, .. }) => {
                prop_assert!((support_z_m - table_z).abs() < 0.001);
                prop_assert!(highest_nearby_m.abs() < 0.001);
            }
            other => prop_assert!(false, "expected NoObjectAtGraspPoint, got {other:?}"),
        }
    }
}

/// Property 3: a spoon handle (10 x 1.4 x 1 cm), the point near one end: the axis is
/// the handle's, the width the handle's.
#[test]
fn spoon_handle_near_its_end() {
    let camera = camera_640();
    let t = robot_from_camera();
    for yaw in [0.0, 0.4, 1.0, 1.6, 2.3, -0.7] {
        let handle = SceneBox::on_table(0.0, 0.3, 0.05, yaw, DVec3::new(0.1, 0.014, 0.01));
        let target = handle.top_centre() + handle.x_axis() * 0.04;
        let point = image_point(&camera, &t, target).unwrap();
        let depth = render_tabletop_depth(&camera, &t, 0.0, &[handle]);
        let grasp = grasp_at(&camera, &depth, point, &GraspOptions::default()).unwrap();
        check_grasp(&grasp, &handle, 0.0, target, &CLEAN).unwrap();
        assert!(grasp.eigenvalue_ratio < 0.2, "{grasp:?}");
    }
}

/// Property 3b: a bent spoon: handle along one direction, a bowl turned by 60
/// degrees at its end. Pinching the handle gives the handle's axis, pinching
/// the bowl end gives the bowl's: the axis is local.
#[test]
fn bent_object_gives_the_local_axis() {
    let camera = camera_640();
    let t = robot_from_camera();
    let handle = SceneBox::on_table(0.0, 0.28, 0.05, 0.0, DVec3::new(0.09, 0.012, 0.01));
    let bowl_yaw = 60f64.to_radians();
    let bowl_axis = DVec3::new(bowl_yaw.cos(), bowl_yaw.sin(), 0.0);
    let joint = DVec3::new(0.325, 0.05, 0.0);
    let bowl_centre = joint + bowl_axis * 0.035;
    let bowl = SceneBox::on_table(
        0.0,
        bowl_centre.x,
        bowl_centre.y,
        bowl_yaw,
        DVec3::new(0.07, 0.03, 0.01),
    );
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[handle, bowl]);
    let on_handle = handle.top_centre() - handle.x_axis() * 0.025;
    let grasp = grasp_at(
        &camera,
        &depth,
        image_point(&camera, &t, on_handle).unwrap(),
        &GraspOptions::default(),
    )
    .unwrap();
    assert!(
        axis_error(grasp.closing_axis, handle.y_axis()) < YAW_TOL_RAD,
        "{grasp:?}"
    );
    assert!(
        (grasp.object_width_m - 0.012).abs() < WIDTH_TOL_M,
        "{grasp:?}"
    );
    let on_bowl = bowl.top_centre() + bowl.x_axis() * 0.01;
    let grasp = grasp_at(
        &camera,
        &depth,
        image_point(&camera, &t, on_bowl).unwrap(),
        &GraspOptions::default(),
    )
    .unwrap();
    assert!(
        axis_error(grasp.closing_axis, bowl.y_axis()) < YAW_TOL_RAD,
        "{grasp:?}"
    );
    assert!(
        (grasp.object_width_m - 0.03).abs() < WIDTH_TOL_M,
        "{grasp:?}"
    );
}

/// A square cube has no preferred axis: the yaw is still valid and the
/// ratio says so.
#[test]
fn square_cube_is_ambiguous_but_valid() {
    let camera = camera_640();
    let t = robot_from_camera();
    let cube = SceneBox::on_table(0.0, 0.3, 0.05, 0.3, DVec3::splat(0.03));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[cube]);
    let point = image_point(&camera, &t, cube.top_centre()).unwrap();
    let grasp = grasp_at(&camera, &depth, point, &GraspOptions::default()).unwrap();
    assert!(grasp.eigenvalue_ratio > 0.6, "{grasp:?}");
    assert!(grasp.yaw_rad.is_finite() && grasp.yaw_rad > -PI / 2.0 && grasp.yaw_rad <= PI / 2.0);
    assert!((grasp.closing_axis.length() - 1.0).abs() < 1e-12);
    // Across any direction the cube is 3 to 4.3 cm wide.
    assert!(
        grasp.object_width_m > 0.027 && grasp.object_width_m < 0.045,
        "{grasp:?}"
    );
}

/// A 3 cm block, turned any way, pointed at anywhere on its top: the pinch
/// goes to the middle of the top (compact, step 7b), and
/// `compact_top_centre` finds the same centre at the top's height.
#[test]
fn compact_block_is_pinched_and_placed_at_its_middle() {
    let camera = camera_640();
    let t = robot_from_camera();
    for (yaw, across, along) in [
        (0.0, 0.4, 0.4),
        (0.3, -0.4, 0.35),
        (0.9, 0.35, -0.4),
        (-1.2, -0.3, -0.3),
    ] {
        let block = SceneBox::on_table(0.0, 0.32, 0.02, yaw, DVec3::splat(0.03));
        let target =
            block.top_centre() + block.x_axis() * (along * 0.03) + block.y_axis() * (across * 0.03);
        let point = image_point(&camera, &t, target).unwrap();
        let depth = render_tabletop_depth(&camera, &t, 0.0, &[block]);
        let grasp = grasp_at(&camera, &depth, point, &GraspOptions::default()).unwrap();
        let off = (grasp.position - block.centre).truncate().length();
        assert!(
            off < CENTRE_TOL_M,
            "yaw {yaw}: pinch {off:.4} m off the middle: {grasp:?}"
        );
        let view = DepthView::metres(640, 480, &depth).unwrap();
        let top = compact_top_centre(&view, &camera, &t, point, &GraspOptions::default())
            .unwrap()
            .expect("a 3 cm block is compact");
        assert!(
            (top - block.top_centre()).length() < CENTRE_TOL_M,
            "yaw {yaw}: top centre {top} vs {}",
            block.top_centre()
        );
    }
}

/// `compact_top_centre` leaves a point alone where it is not on a compact
/// object: on the table, on a long bar, on a wide slab (a plate's size).
#[test]
fn compact_top_centre_ignores_what_is_not_a_block() {
    let camera = camera_640();
    let t = robot_from_camera();
    let bar = SceneBox::on_table(0.0, 0.3, -0.05, 0.5, DVec3::new(0.12, 0.02, 0.02));
    let slab = SceneBox::on_table(0.0, 0.3, 0.12, 0.2, DVec3::new(0.16, 0.16, 0.015));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[bar, slab]);
    let view = DepthView::metres(640, 480, &depth).unwrap();
    for at in [
        DVec3::new(0.25, 0.03, 0.0),
        bar.top_centre() + bar.x_axis() * 0.03,
        slab.top_centre() + slab.x_axis() * 0.02,
    ] {
        let point = image_point(&camera, &t, at).unwrap();
        let top = compact_top_centre(&view, &camera, &t, point, &GraspOptions::default()).unwrap();
        assert_eq!(top, None, "at {at}");
    }
}

/// An open basket of thin boxes (16 x 12 cm, walls 6 cm high and 8 mm
/// thick, a 1 cm floor), turned: `footprint_top_centre` puts a point on its
/// far wall, its near wall, a side wall's top or its floor at the basket's
/// middle at its rim's height (the camera sees the far wall's inner face
/// and the near wall's outer one); a point on a plate-sized slab goes to
/// the slab's middle. On the table, or with a radius the basket runs past,
/// there is nothing to move to.
#[test]
fn footprint_top_centre_finds_a_baskets_middle_wherever_it_is_pointed_at() {
    let camera = camera_640();
    let t = robot_from_camera();
    let (x, y, yaw): (f64, f64, f64) = (0.34, 0.02, 0.35);
    let (length, width, height, wall) = (0.16, 0.12, 0.06, 0.008);
    let along = DVec3::new(yaw.cos(), yaw.sin(), 0.0);
    let across = DVec3::new(-yaw.sin(), yaw.cos(), 0.0);
    let at = |a: f64, b: f64| DVec3::new(x, y, 0.0) + along * a + across * b;
    let part = |a: f64, b: f64, size: DVec3| {
        let c = at(a, b);
        SceneBox::on_table(0.0, c.x, c.y, yaw, size)
    };
    let basket = [
        part(0.0, 0.0, DVec3::new(length, width, 0.01)),
        part((length - wall) / 2.0, 0.0, DVec3::new(wall, width, height)),
        part(-(length - wall) / 2.0, 0.0, DVec3::new(wall, width, height)),
        part(0.0, (width - wall) / 2.0, DVec3::new(length, wall, height)),
        part(0.0, -(width - wall) / 2.0, DVec3::new(length, wall, height)),
    ];
    let slab = SceneBox::on_table(0.0, 0.30, -0.16, 0.2, DVec3::new(0.16, 0.16, 0.015));
    let mut scene = basket.to_vec();
    scene.push(slab);
    let depth = render_tabletop_depth(&camera, &t, 0.0, &scene);
    let view = DepthView::metres(640, 480, &depth).unwrap();
    let options = GraspOptions {
        support_radius_m: 0.2,
        ..GraspOptions::default()
    };
    let middle = at(0.0, 0.0) + DVec3::Z * height;
    for (what, point) in [
        (
            "far wall",
            at((length - wall) / 2.0, 0.02) + DVec3::Z * 0.03,
        ),
        ("near wall", at(-length / 2.0, -0.02) + DVec3::Z * 0.04),
        (
            "side wall's top",
            at(0.03, (width - wall) / 2.0) + DVec3::Z * height,
        ),
        ("floor", at(0.05, 0.0) + DVec3::Z * 0.01),
    ] {
        let point = image_point(&camera, &t, point).unwrap();
        let found = footprint_top_centre(&view, &camera, &t, point, &options)
            .unwrap()
            .unwrap_or_else(|| panic!("{what}: no footprint"));
        let off = (found - middle).truncate().length();
        assert!(off < 0.01, "{what}: {found} is {off:.4} m off {middle}");
        assert!((found.z - height).abs() < HEIGHT_TOL_M, "{what}: {found}");
    }
    let on_slab = image_point(&camera, &t, slab.top_centre() + slab.x_axis() * 0.06).unwrap();
    let found = footprint_top_centre(&view, &camera, &t, on_slab, &options)
        .unwrap()
        .unwrap();
    // The footprint's quantiles cut the near corners' denser pixels less
    // than the far ones': a few millimetres toward the camera.
    assert!(
        (found - slab.top_centre()).length() < 0.008,
        "slab: {found} vs {}",
        slab.top_centre()
    );
    let table = image_point(&camera, &t, DVec3::new(0.25, 0.2, 0.0)).unwrap();
    assert_eq!(
        footprint_top_centre(&view, &camera, &t, table, &options).unwrap(),
        None
    );
    let narrow = GraspOptions {
        support_radius_m: 0.06,
        ..GraspOptions::default()
    };
    let far_wall = image_point(
        &camera,
        &t,
        at((length - wall) / 2.0, 0.0) + DVec3::Z * 0.03,
    );
    assert_eq!(
        footprint_top_centre(&view, &camera, &t, far_wall.unwrap(), &narrow).unwrap(),
        None,
        "a basket wider than the radius is cut"
    );
}

/// Step 9: a flat box (8.3 x 4.3 x 2 cm, the jaws closing across its 4.3
/// cm) with a tall box 3.3 cm beside it along the closing axis, overlapping
/// half its length: the Panda-sized hand (20 x 6.4 cm, 3.1 cm above the
/// pinch) would hit the tall box, so the pinch slides along the flat box
/// away from it; unchecked, it stays at the target. A neighbour along the
/// whole length leaves the grasp where it was and says the hand is blocked.
#[test]
fn the_hand_keeps_clear_of_a_tall_neighbour() {
    let camera = camera_640();
    let t = robot_from_camera();
    let flat = SceneBox::on_table(0.0, 0.30, 0.0, 0.0, DVec3::new(0.083, 0.043, 0.02));
    let panda = GraspOptions {
        max_opening_m: 0.08,
        compact_extent_m: 0.075,
        max_grasp_depth_m: 0.03,
        hand_half_length_m: 0.1,
        hand_half_width_m: 0.032,
        hand_height_m: 0.031,
        ..GraspOptions::default()
    };
    let beside = |x: f64, length: f64| {
        SceneBox::on_table(
            0.0,
            x,
            -(0.0215 + 0.033 + 0.04),
            0.0,
            DVec3::new(length, 0.08, 0.08),
        )
    };
    let point = image_point(&camera, &t, flat.top_centre()).unwrap();

    let half_over = render_tabletop_depth(&camera, &t, 0.0, &[flat, beside(0.355, 0.08)]);
    let unchecked = GraspOptions {
        hand_half_length_m: 0.0,
        ..panda
    };
    let stays = grasp_at(&camera, &half_over, point, &unchecked).unwrap();
    assert!((stays.position.x - 0.30).abs() < CENTRE_TOL_M, "{stays:?}");
    assert_eq!(stays.hand_blocked_points, 0);
    let slid = grasp_at(&camera, &half_over, point, &panda).unwrap();
    assert!(
        axis_error(slid.closing_axis, DVec3::Y) < 0.1,
        "the jaws still close across the box: {slid:?}"
    );
    // Clear of the neighbour (its near end at x = 0.315) by the hand's half
    // width, and still 1 cm inside the box's end (x = 0.2585).
    assert!(
        slid.position.x <= 0.315 - 0.032 + 0.003 && slid.position.x >= 0.2685 - 0.003,
        "{slid:?}"
    );
    assert!(
        (slid.position.y - flat.centre.y).abs() < CENTRE_TOL_M,
        "{slid:?}"
    );
    assert_eq!(slid.hand_blocked_points, 0);

    let all_along = render_tabletop_depth(&camera, &t, 0.0, &[flat, beside(0.30, 0.2)]);
    let blocked = grasp_at(&camera, &all_along, point, &panda).unwrap();
    assert!(
        blocked.hand_blocked_points >= panda.min_points,
        "{blocked:?}"
    );
    assert!(
        (blocked.position.x - 0.30).abs() < CENTRE_TOL_M,
        "{blocked:?}"
    );
}

/// A tray held by its near wall (a bowl by its rim): the pinch is on the
/// wall, the footprint centre is the tray's middle, a wall's half span away.
#[test]
fn a_rim_grasp_reports_the_object_centre() {
    let camera = camera_640();
    let t = robot_from_camera();
    let panda = GraspOptions {
        max_opening_m: 0.08,
        compact_extent_m: 0.075,
        max_grasp_depth_m: 0.03,
        support_radius_m: 0.18,
        ..GraspOptions::default()
    };
    for (centre, yaw) in [
        (DVec3::new(0.30, 0.0, 0.0), 0.0),
        (DVec3::new(0.28, 0.04, 0.0), 0.3),
    ] {
        // Four 5 mm walls, 4 cm tall, around a 12 cm square.
        let (half, wall, tall) = (0.06, 0.005, 0.04);
        let along = DVec3::new(f64::cos(yaw), f64::sin(yaw), 0.0);
        let across = DVec3::new(-along.y, along.x, 0.0);
        let walls: Vec<SceneBox> = [
            (along, true),
            (-along, true),
            (across, false),
            (-across, false),
        ]
        .into_iter()
        .map(|(normal, spans_across)| {
            let at = centre + normal * (half - wall / 2.0);
            let size = if spans_across {
                DVec3::new(wall, 2.0 * half, tall)
            } else {
                DVec3::new(2.0 * half, wall, tall)
            };
            SceneBox::on_table(0.0, at.x, at.y, yaw, size)
        })
        .collect();
        let depth = render_tabletop_depth(&camera, &t, 0.0, &walls);
        // The wall nearest the camera, at its top.
        let near = centre - along * (half - wall / 2.0) + DVec3::Z * tall;
        let grasp = grasp_at(
            &camera,
            &depth,
            image_point(&camera, &t, near).unwrap(),
            &panda,
        )
        .unwrap();
        assert!(
            (grasp.position.truncate() - near.truncate()).length() < 0.006,
            "the pinch is on the near wall: {grasp:?}"
        );
        let found = grasp
            .footprint_centre
            .expect("the whole tray is in the window");
        assert!(
            (found - centre.truncate()).length() < 0.006,
            "the footprint centre is the tray's middle {centre}: {grasp:?}"
        );
        // A window that ends inside the tray cuts it: its centre is unknown.
        let short = GraspOptions {
            support_radius_m: 0.08,
            ..panda
        };
        let cut = grasp_at(
            &camera,
            &depth,
            image_point(&camera, &t, near).unwrap(),
            &short,
        )
        .unwrap();
        assert_eq!(cut.footprint_centre, None, "{cut:?}");
    }
}

/// A thin wall with a low ledge along its near side (a bowl's rim above its
/// floor): with every point counted, the ledge widens the part the jaws
/// close on; with the pads' reach, only the wall is between them.
#[test]
fn the_width_at_the_pads_leaves_out_what_lies_below_them() {
    let camera = camera_640();
    let t = robot_from_camera();
    let wall = SceneBox::on_table(0.0, 0.30, 0.0, 0.0, DVec3::new(0.006, 0.08, 0.04));
    let ledge = SceneBox::on_table(0.0, 0.282, 0.0, 0.0, DVec3::new(0.03, 0.08, 0.006));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[wall, ledge]);
    let point = image_point(&camera, &t, wall.top_centre()).unwrap();
    let all = GraspOptions {
        max_opening_m: 0.08,
        compact_extent_m: 0.02,
        max_grasp_depth_m: 0.02,
        ..GraspOptions::default()
    };
    let wide = grasp_at(&camera, &depth, point, &all).unwrap();
    assert!(wide.object_width_m > 0.03, "the ledge counts: {wide:?}");
    let at_pads = GraspOptions {
        pad_reach_m: 0.01,
        ..all
    };
    let narrow = grasp_at(&camera, &depth, point, &at_pads).unwrap();
    assert!(
        narrow.object_width_m < 0.015,
        "only the wall is between the pads: {narrow:?}"
    );
    assert!(
        (narrow.position.x - 0.30).abs() < CENTRE_TOL_M,
        "the pinch stays on the wall: {narrow:?}"
    );
    let bad = GraspOptions {
        pad_reach_m: -0.01,
        ..all
    };
    let message = grasp_at(&camera, &depth, point, &bad)
        .unwrap_err()
        .to_string();
    assert!(message.contains("pad_reach_m"), "{message}");
}

/// A box wider than the jaws in both directions is an error naming both widths.
#[test]
fn too_wide_is_an_error() {
    let camera = camera_640();
    let t = robot_from_camera();
    let slab = SceneBox::on_table(0.0, 0.3, 0.05, 0.2, DVec3::new(0.09, 0.07, 0.02));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[slab]);
    let point = image_point(&camera, &t, slab.top_centre()).unwrap();
    let options = GraspOptions {
        local_radius_m: 0.06,
        ..GraspOptions::default()
    };
    let err = grasp_at(&camera, &depth, point, &options).unwrap_err();
    match err {
        GeometryError::ObjectTooWide {
            width_m,
            max_opening_m,
        } => {
            assert!((width_m - 0.07).abs() < 0.005, "{width_m}");
            assert_eq!(max_opening_m, 0.052);
        }
        other => panic!("expected ObjectTooWide, got {other:?}"),
    }
    assert!(err.to_string().contains("0.052"), "{err}");
}

/// Property 5: the other errors: outside the image, a NaN or short heatmap, bad
/// options, no depth at all, a depth image of the wrong size.
#[test]
fn input_errors() {
    assert!(matches!(
        GraspTarget::at(-0.1, 0.5),
        Err(GeometryError::NormalizedOutOfRange { axis: 'x', .. })
    ));
    assert!(matches!(
        GraspTarget::at(0.5, 1.01),
        Err(GeometryError::NormalizedOutOfRange { axis: 'y', .. })
    ));
    let mut logits = vec![0.0f32; 8 * 6];
    logits[13] = f32::NAN;
    assert!(matches!(
        GraspHeatmap::new(&logits, 8, 6),
        Err(GeometryError::HeatmapNotFinite { row: 1, col: 5, value }) if value.is_nan()
    ));
    logits[13] = f32::INFINITY;
    assert!(
        GraspHeatmap::new(&logits, 8, 6)
            .unwrap_err()
            .to_string()
            .contains("row 1, col 5 is inf")
    );
    assert!(matches!(
        GraspHeatmap::new(&logits[..40], 8, 6),
        Err(GeometryError::HeatmapShape {
            expected: 48,
            actual: 40,
            ..
        })
    ));

    let camera = camera_640();
    let t = robot_from_camera();
    let cube = SceneBox::on_table(0.0, 0.3, 0.05, 0.3, DVec3::new(0.03, 0.02, 0.03));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[cube]);
    let point = image_point(&camera, &t, cube.top_centre()).unwrap();
    // Each option set outside its range, one at a time.
    type Edit = fn(&mut GraspOptions);
    let bad_options: [(&str, Edit); 12] = [
        ("support_radius_m", |o| o.support_radius_m = 0.0),
        ("min_object_height_m", |o| o.min_object_height_m = f64::NAN),
        ("local_radius_m", |o| o.local_radius_m = 0.5),
        ("max_object_height_m", |o| o.max_object_height_m = 0.003),
        ("max_opening_m", |o| o.max_opening_m = -0.05),
        ("opening_margin_m", |o| o.opening_margin_m = f64::INFINITY),
        ("grasp_height_fraction", |o| o.grasp_height_fraction = 1.5),
        ("width_percentile", |o| o.width_percentile = 0.3),
        ("top_percentile", |o| o.top_percentile = 0.2),
        ("heatmap_threshold", |o| o.heatmap_threshold = 0.0),
        ("min_points", |o| o.min_points = 2),
        ("max_depth_step_m", |o| o.max_depth_step_m = 0.0),
    ];
    for (name, edit) in bad_options {
        let mut options = GraspOptions::default();
        edit(&mut options);
        let err = grasp_at(&camera, &depth, point, &options).unwrap_err();
        assert!(
            matches!(err, GeometryError::InvalidGraspOption { name: n, .. } if n == name),
            "{name}: {err}"
        );
        assert!(err.to_string().contains(name), "{err}");
    }

    let holes = vec![0.0f32; depth.len()];
    let err = grasp_at(&camera, &holes, point, &GraspOptions::default()).unwrap_err();
    assert!(
        matches!(err, GeometryError::NoDepthAtGraspPoint { search_px: 4, .. }),
        "{err}"
    );

    let small = vec![0.5f32; 160 * 120];
    let view = DepthView::metres(160, 120, &small).unwrap();
    assert!(matches!(
        compute_grasp(
            &view,
            &camera,
            &t,
            &GraspTarget::new(point),
            &GraspOptions::default()
        ),
        Err(GeometryError::DepthCameraSizeMismatch {
            depth_width: 160,
            camera_width: 640,
            ..
        })
    ));
}

/// The heatmap: a blob over the object keeps the grasp; a blob elsewhere
/// is an error rather than a silent unweighted grasp.
#[test]
fn heatmap_weights_and_misses() {
    let camera = camera_640();
    let t = robot_from_camera();
    let b = SceneBox::on_table(0.0, 0.3, 0.05, 0.5, DVec3::new(0.045, 0.02, 0.02));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
    let view = DepthView::metres(640, 480, &depth).unwrap();
    let point = image_point(&camera, &t, b.top_centre()).unwrap();
    let (hw, hh) = (64u32, 48u32);
    let blob = |centre: NormalizedPoint| -> Vec<f32> {
        let (cj, ci) = (
            centre.x() * f64::from(hw - 1),
            centre.y() * f64::from(hh - 1),
        );
        (0..hh)
            .flat_map(|i| {
                (0..hw).map(move |j| {
                    let d2 = (f64::from(j) - cj).powi(2) + (f64::from(i) - ci).powi(2);
                    (-d2 / (2.0 * 3.0f64.powi(2))) as f32
                })
            })
            .collect()
    };
    let on_object = blob(point);
    let heatmap = GraspHeatmap::new(&on_object, hw, hh).unwrap();
    let target = GraspTarget::new(point).with_heatmap(heatmap);
    let grasp = compute_grasp(&view, &camera, &t, &target, &GraspOptions::default()).unwrap();
    check_grasp(&grasp, &b, 0.0, b.top_centre(), &CLEAN).unwrap();

    let far = NormalizedPoint::new(0.05, 0.05).unwrap();
    let elsewhere = blob(far);
    let target =
        GraspTarget::new(point).with_heatmap(GraspHeatmap::new(&elsewhere, hw, hh).unwrap());
    let err = compute_grasp(&view, &camera, &t, &target, &GraspOptions::default()).unwrap_err();
    assert!(
        matches!(err, GeometryError::HeatmapMissesObject { kept: 0, .. }),
        "{err}"
    );
}

/// u16 millimetre images work the same as metres.
#[test]
fn millimetre_depth() {
    let camera = camera_640();
    let t = robot_from_camera();
    let b = SceneBox::on_table(0.0, 0.25, 0.0, -0.4, DVec3::new(0.02, 0.04, 0.05));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
    let mm: Vec<u16> = depth.iter().map(|d| (d * 1000.0).round() as u16).collect();
    let view = DepthView::millimetres(640, 480, &mm).unwrap();
    let point = image_point(&camera, &t, b.top_centre()).unwrap();
    let grasp = compute_grasp(
        &view,
        &camera,
        &t,
        &GraspTarget::new(point),
        &GraspOptions::default(),
    )
    .unwrap();
    let rounded = Tolerances {
        yaw: YAW_TOL_RAD,
        centre: CENTRE_TOL_M,
        height: 0.004,
        width: 0.004,
        support: SUPPORT_TOL_M,
    };
    check_grasp(&grasp, &b, 0.0, b.top_centre(), &rounded).unwrap();
}

/// Wall time of one grasp on a 640x480 image (run with `--release --
/// --ignored --nocapture`; the criterion bench `geometry/grasp` is the
/// reference measurement).
#[test]
#[ignore = "timing, not a property"]
fn timing_640x480() {
    let camera = camera_640();
    let t = robot_from_camera();
    let b = SceneBox::on_table(0.0, 0.3, 0.05, 0.5, DVec3::new(0.045, 0.02, 0.03));
    let depth = render_tabletop_depth(&camera, &t, 0.0, &[b]);
    let point = image_point(&camera, &t, b.top_centre()).unwrap();
    let options = GraspOptions::default();
    grasp_at(&camera, &depth, point, &options).unwrap();
    let runs = 200;
    let start = std::time::Instant::now();
    for _ in 0..runs {
        std::hint::black_box(
            grasp_at(&camera, std::hint::black_box(&depth), point, &options).unwrap(),
        );
    }
    println!(
        "compute_grasp 640x480: {:?} per call",
        start.elapsed() / runs
    );
}
