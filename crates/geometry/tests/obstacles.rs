//! Obstacles from depth against a ray-cast synthetic scene: a table plane and
//! yawed boxes resting on it, seen by SimplerEnv's third-view camera (640x480
//! and a 160x120 rescale of it).
#![allow(clippy::unwrap_used)]

use glam::{DVec2, DVec3};
use proptest::prelude::*;
use pvla_geometry::{
    DepthObstacles, DepthView, GeometryError, ObstacleBox, ObstacleOptions, PinholeCamera,
    RigidTransform, WorkspaceCrop, obstacles_from_depth,
};

// --- The synthetic renderer -------------------------------------------------

/// A box resting on the table: footprint centre, full side lengths along its
/// own x and y, height, yaw about z.
#[derive(Debug, Clone, Copy)]
struct TrueBox {
    center: DVec2,
    size: DVec2,
    height: f64,
    yaw: f64,
}

impl TrueBox {
    fn corners(&self) -> [DVec2; 4] {
        let (u, v) = self.axes();
        let (a, b) = (self.size.x / 2.0, self.size.y / 2.0);
        [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
            .map(|(s, t)| self.center + u * (s * a) + v * (t * b))
    }

    fn axes(&self) -> (DVec2, DVec2) {
        let u = DVec2::from_angle(self.yaw);
        (u, u.perp())
    }
}

#[derive(Debug, Clone)]
struct Scene {
    table_z: f64,
    boxes: Vec<TrueBox>,
}

/// What a ray hits first.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Hit {
    Table,
    Box(usize),
}

/// The table is finite (x -0.2..0.9, y -0.6..0.6): beyond its edge the
/// sensor reads nothing.
const TABLE_X: (f64, f64) = (-0.2, 0.9);
const TABLE_Y: (f64, f64) = (-0.6, 0.6);

impl Scene {
    /// The first hit along origin + t dir, t > 0.
    fn cast(&self, origin: DVec3, dir: DVec3) -> Option<(f64, Hit)> {
        let mut best: Option<(f64, Hit)> = None;
        let mut consider = |t: f64, hit: Hit| {
            if t > 1e-9 && best.is_none_or(|(b, _)| t < b) {
                best = Some((t, hit));
            }
        };
        if dir.z < -1e-12 {
            let t = (self.table_z - origin.z) / dir.z;
            let p = origin + dir * t;
            if (TABLE_X.0..=TABLE_X.1).contains(&p.x) && (TABLE_Y.0..=TABLE_Y.1).contains(&p.y) {
                consider(t, Hit::Table);
            }
        }
        for (i, b) in self.boxes.iter().enumerate() {
            // The slab test in the box frame.
            let (u, v) = b.axes();
            let c = DVec3::new(b.center.x, b.center.y, self.table_z + b.height / 2.0);
            let rel = origin - c;
            let o = DVec3::new(rel.truncate().dot(u), rel.truncate().dot(v), rel.z);
            let d = DVec3::new(dir.truncate().dot(u), dir.truncate().dot(v), dir.z);
            let half = DVec3::new(b.size.x / 2.0, b.size.y / 2.0, b.height / 2.0);
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k].abs() > half[k] {
                        t0 = f64::INFINITY;
                    }
                    continue;
                }
                let (a, e) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
                t0 = t0.max(a.min(e));
                t1 = t1.min(a.max(e));
            }
            if t0 <= t1 && t0 > 0.0 {
                consider(t0, Hit::Box(i));
            }
        }
        best
    }

    /// z-depth per pixel (0 where nothing is hit), row-major.
    fn render(&self, camera: &PinholeCamera, robot_from_camera: &RigidTransform) -> Vec<f32> {
        let origin = robot_from_camera.translation();
        let mut depth = Vec::with_capacity((camera.width() * camera.height()) as usize);
        for row in 0..camera.height() {
            for col in 0..camera.width() {
                // Camera-frame ray with z = 1, so the hit parameter is the z-depth.
                let ray = DVec3::new(
                    (f64::from(col) - camera.cx()) / camera.fx(),
                    (f64::from(row) - camera.cy()) / camera.fy(),
                    1.0,
                );
                let dir = robot_from_camera.transform_vector(ray);
                depth.push(self.cast(origin, dir).map_or(0.0, |(t, _)| t as f32));
            }
        }
        depth
    }

    /// Whether the camera sees `point` on box `i` (nothing in front of it).
    fn sees(&self, camera_at: DVec3, point: DVec3, i: usize) -> bool {
        let dir = point - camera_at;
        matches!(self.cast(camera_at, dir), Some((t, Hit::Box(j))) if j == i && t > 1.0 - 1e-6)
    }

    /// Whether box `i`'s top face is seen at its centre and at points 35 %
    /// of the way to each corner.
    fn top_face_visible(&self, camera_at: DVec3, i: usize) -> bool {
        let b = self.boxes[i];
        let top = self.table_z + b.height - 1e-7;
        let mut points = vec![b.center];
        points.extend(b.corners().map(|c| b.center + (c - b.center) * 0.7));
        points
            .into_iter()
            .all(|p| self.sees(camera_at, DVec3::new(p.x, p.y, top), i))
    }
}

/// Sensor imperfections: Gaussian depth noise and dropped pixels, from a
/// seeded xorshift so every case is reproducible.
fn corrupt(depth: &mut [f32], sigma_m: f64, drop_fraction: f64, seed: u64) {
    let mut state = seed | 1;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    for d in depth.iter_mut() {
        if *d == 0.0 {
            continue;
        }
        if uniform() < drop_fraction {
            *d = 0.0;
            continue;
        }
        let (a, b) = (uniform(), uniform());
        let gauss = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
        *d = (f64::from(*d) + sigma_m * gauss) as f32;
    }
}

// --- The camera and the two resolutions -------------------------------------

/// SimplerEnv's third-view camera: at (0, -0.16, 0.36), optical axis along
/// (1, 0.553, -1.085), image x horizontal, image y down.
fn robot_from_camera() -> RigidTransform {
    let eye = DVec3::new(0.0, -0.16, 0.36);
    let forward = DVec3::new(1.0, 0.553, -1.085).normalize();
    RigidTransform::look_at(eye, eye + forward, DVec3::Z).unwrap()
}

fn camera_640() -> PinholeCamera {
    PinholeCamera::new(640, 480, 623.588, 623.588, 319.501, 239.545).unwrap()
}

/// A resolution and the options that suit it.
#[derive(Debug, Clone, Copy)]
struct Setup {
    camera: PinholeCamera,
    options: ObstacleOptions,
}

/// 640x480 with the default options.
fn full() -> Setup {
    Setup {
        camera: camera_640(),
        options: ObstacleOptions::default(),
    }
}

/// 160x120: 4 mm pixels on the far table, so every pixel, a 1 cm grid and
/// fewer points per object.
fn coarse() -> Setup {
    Setup {
        camera: camera_640().rescaled(160, 120).unwrap(),
        options: ObstacleOptions {
            stride: 1,
            cell_m: 0.01,
            min_points: 6,
            ..ObstacleOptions::default()
        },
    }
}

fn setup() -> impl Strategy<Value = (Setup, bool)> {
    prop_oneof![Just((full(), true)), Just((coarse(), false))]
}

fn table_z() -> impl Strategy<Value = f64> {
    prop_oneof![2 => Just(0.0), 1 => Just(-0.02), 1 => Just(0.03)]
}

/// Sides 2-8 cm, height 1-6 cm, any yaw, x 0.2-0.4, y -0.1-0.2.
fn true_box() -> impl Strategy<Value = TrueBox> {
    (
        0.2f64..0.4,
        -0.1f64..0.2,
        0.02f64..0.08,
        0.02f64..0.08,
        0.01f64..0.06,
        -std::f64::consts::PI..std::f64::consts::PI,
    )
        .prop_map(|(x, y, sx, sy, height, yaw)| TrueBox {
            center: DVec2::new(x, y),
            size: DVec2::new(sx, sy),
            height,
            yaw,
        })
}

fn run(scene: &Scene, setup: &Setup, noise: Option<u64>) -> DepthObstacles {
    let t = robot_from_camera();
    let mut depth = scene.render(&setup.camera, &t);
    if let Some(seed) = noise {
        corrupt(&mut depth, 0.001, 0.1, seed);
    }
    let view = DepthView::metres(setup.camera.width(), setup.camera.height(), &depth).unwrap();
    obstacles_from_depth(&view, &setup.camera, &t, &setup.options).unwrap()
}

/// |a - b| modulo pi/2, in [0, pi/4].
fn yaw_error_mod_quarter(a: f64, b: f64) -> f64 {
    let q = std::f64::consts::FRAC_PI_2;
    let d = (a - b).rem_euclid(q);
    d.min(q - d)
}

/// A point at the box's mid-height above its footprint point `xy`.
fn mid(scene: &Scene, b: &TrueBox, xy: DVec2) -> DVec3 {
    DVec3::new(xy.x, xy.y, scene.table_z + b.height / 2.0)
}

/// The rectangles are apart by at least `gap` along one of their edge
/// normals (a lower bound on their distance).
fn separated(a: &TrueBox, b: &TrueBox, gap: f64) -> bool {
    let (au, av) = a.axes();
    let (bu, bv) = b.axes();
    [au, av, bu, bv].into_iter().any(|axis| {
        let range = |r: &TrueBox| {
            r.corners()
                .iter()
                .map(|c| c.dot(axis))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                })
        };
        let (ra, rb) = (range(a), range(b));
        rb.0 - ra.1 >= gap || ra.0 - rb.1 >= gap
    })
}

/// Tolerances: noiseless and with sensor noise (1 mm, 10 % dropped).
struct Tolerance {
    support_m: f64,
    top_m: f64,
    yaw_rad: f64,
}

const CLEAN: Tolerance = Tolerance {
    support_m: 0.002,
    top_m: 0.002,
    yaw_rad: 0.07,
};
const NOISY: Tolerance = Tolerance {
    support_m: 0.002,
    top_m: 0.004,
    yaw_rad: 0.12,
};

/// The single-box checks, shared by the clean and the noisy property.
fn check_one_box(
    scene: &Scene,
    setup: &Setup,
    world: &DepthObstacles,
    tol: &Tolerance,
) -> std::result::Result<(), TestCaseError> {
    let b = &scene.boxes[0];
    prop_assert!(
        (world.support_z - scene.table_z).abs() < tol.support_m,
        "support {} vs {}",
        world.support_z,
        scene.table_z
    );
    prop_assert_eq!(world.objects.len(), 1, "{:#?}", world.objects);
    let found = &world.objects[0];
    prop_assert_eq!(&found.name, "depth/0");
    prop_assert!(
        found.contains_point(mid(scene, b, b.center), 0.0),
        "{found:?} misses the top face centre"
    );
    let top = scene.table_z + b.height;
    let found_top = found.top_z() - setup.options.padding_m;
    prop_assert!(
        (found_top - top).abs() < tol.top_m,
        "top {found_top} vs {top}"
    );
    prop_assert!((found.center.z - found.half_extents.z - world.support_z).abs() < 1e-9);
    let (long, short) = (b.size.max_element(), b.size.min_element());
    if long > 1.3 * short {
        let err = yaw_error_mod_quarter(found.yaw(), b.yaw);
        prop_assert!(
            err < tol.yaw_rad,
            "yaw {} vs {} (error {err})",
            found.yaw(),
            b.yaw
        );
    }
    Ok(())
}

fn check_two_boxes(
    scene: &Scene,
    world: &DepthObstacles,
    tol: &Tolerance,
) -> std::result::Result<(), TestCaseError> {
    prop_assert!((world.support_z - scene.table_z).abs() < tol.support_m);
    prop_assert_eq!(world.objects.len(), 2, "{:#?}", world.objects);
    let owner = |b: &TrueBox| {
        world
            .objects
            .iter()
            .position(|o| o.contains_point(mid(scene, b, b.center), 0.0))
    };
    let (a, b) = (owner(&scene.boxes[0]), owner(&scene.boxes[1]));
    prop_assert!(
        a.is_some() && b.is_some() && a != b,
        "{a:?} {b:?} {:#?}",
        world.objects
    );
    let (first, second) = (&world.objects[0], &world.objects[1]);
    prop_assert!(
        (first.center.x, first.center.y) <= (second.center.x, second.center.y),
        "not sorted"
    );
    prop_assert_eq!((&first.name[..], &second.name[..]), ("depth/0", "depth/1"));
    Ok(())
}

fn two_box_scene() -> impl Strategy<Value = Scene> {
    (table_z(), true_box(), true_box())
        .prop_filter("boxes closer than 4 cm", |(_, a, b)| separated(a, b, 0.04))
        .prop_map(|(table_z, a, b)| Scene {
            table_z,
            boxes: vec![a, b],
        })
}

fn all_tops_visible(scene: &Scene) -> bool {
    let eye = robot_from_camera().translation();
    (0..scene.boxes.len()).all(|i| scene.top_face_visible(eye, i))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// 1 and 5. One box on a table at one of three heights: one object box
    /// containing the top face centre, top and support within 2 mm, yaw
    /// within 4 degrees modulo 90 when the sides differ by more than 30 %.
    #[test]
    fn one_box_is_found((setup, _) in setup(), table_z in table_z(), b in true_box()) {
        let scene = Scene { table_z, boxes: vec![b] };
        let world = run(&scene, &setup, None);
        check_one_box(&scene, &setup, &world, &CLEAN)?;
    }

    /// 2. Two boxes at least 4 cm apart whose top faces the camera sees:
    /// two object boxes, each containing its own box's centre.
    #[test]
    fn two_separated_boxes_are_two_objects((setup, _) in setup(), scene in two_box_scene()) {
        prop_assume!(all_tops_visible(&scene));
        let world = run(&scene, &setup, None);
        check_two_boxes(&scene, &world, &CLEAN)?;
    }

    /// 4. With 1 mm depth noise and 10 % of the pixels dropped the counts
    /// hold; top within 4 mm, yaw within 7 degrees.
    #[test]
    fn noise_keeps_the_counts(
        (setup, _) in setup(),
        table_z in table_z(),
        b in true_box(),
        two in two_box_scene(),
        seed in any::<u64>(),
    ) {
        let empty = Scene { table_z, boxes: Vec::new() };
        let world = run(&empty, &setup, Some(seed));
        prop_assert!(world.objects.is_empty(), "{:#?}", world.objects);
        prop_assert!((world.support_z - table_z).abs() < NOISY.support_m);

        let one = Scene { table_z, boxes: vec![b] };
        check_one_box(&one, &setup, &run(&one, &setup, Some(seed)), &NOISY)?;

        if all_tops_visible(&two) {
            check_two_boxes(&two, &run(&two, &setup, Some(seed)), &NOISY)?;
        }
    }
}

// --- Fixed cases ------------------------------------------------------------

fn one_box() -> TrueBox {
    TrueBox {
        center: DVec2::new(0.3, 0.05),
        size: DVec2::new(0.06, 0.03),
        height: 0.04,
        yaw: 0.5,
    }
}

/// Property 3, an empty table: no objects, the support found at its height
/// and as a thin box under the crop.
#[test]
fn empty_table_has_only_the_support() {
    for setup in [full(), coarse()] {
        let world = run(
            &Scene {
                table_z: 0.0,
                boxes: Vec::new(),
            },
            &setup,
            None,
        );
        assert!(world.objects.is_empty(), "{:#?}", world.objects);
        assert!(world.support_z.abs() < 1e-4, "{}", world.support_z);
        let s = &world.support;
        assert_eq!(s.name, "support");
        assert!((s.top_z() - world.support_z).abs() < 1e-12);
        assert!((s.half_extents.z * 2.0 - 0.02).abs() < 1e-12);
        assert!((s.center.x - 0.35).abs() < 1e-12 && s.center.y.abs() < 1e-12);
        assert_eq!(s.half_extents.truncate(), DVec2::new(0.35, 0.4));
        assert!(s.points > 1000, "{}", s.points);
        assert_eq!(world.boxes().count(), 1);
    }
}

/// Property 5: tables below and above the robot's base.
#[test]
fn table_heights() {
    for table_z in [-0.02, 0.03] {
        for setup in [full(), coarse()] {
            let scene = Scene {
                table_z,
                boxes: vec![one_box()],
            };
            let world = run(&scene, &setup, None);
            assert!(
                (world.support_z - table_z).abs() < 1e-3,
                "{}",
                world.support_z
            );
            assert_eq!(world.objects.len(), 1);
            let o = &world.objects[0];
            assert!((o.top_z() - setup.options.padding_m - (table_z + 0.04)).abs() < 2e-3);
            assert!(yaw_error_mod_quarter(o.yaw(), 0.5) < 0.05, "{}", o.yaw());
            // x along the longer side.
            assert!(o.half_extents.x >= o.half_extents.y);
        }
    }
}

/// The box of a clearly rectangular object: extents close to the truth plus
/// padding, the long side as x, yaw in (-pi/2, pi/2].
#[test]
fn box_extents_and_canonical_yaw() {
    let scene = Scene {
        table_z: 0.0,
        boxes: vec![TrueBox {
            yaw: 0.5 + std::f64::consts::PI,
            ..one_box()
        }],
    };
    let setup = full();
    let o = run(&scene, &setup, None).objects.remove(0);
    let pad = setup.options.padding_m;
    assert!((o.yaw() - 0.5).abs() < 0.03, "{}", o.yaw());
    assert!((o.half_extents.x - pad - 0.03).abs() < 3e-3, "{o:?}");
    assert!((o.half_extents.y - pad - 0.015).abs() < 3e-3, "{o:?}");
    assert!(
        (o.center.truncate() - DVec2::new(0.3, 0.05)).length() < 3e-3,
        "{o:?}"
    );
    // Every true corner is inside the padded box.
    for c in one_box().corners() {
        assert!(o.contains_point(DVec3::new(c.x, c.y, 0.02), 0.0), "{c}");
    }
}

/// The same scene twice gives the same world, and millimetre depth gives the
/// same objects as metres within a millimetre.
#[test]
fn deterministic_and_millimetres_agree() {
    let scene = Scene {
        table_z: 0.0,
        boxes: vec![
            one_box(),
            TrueBox {
                center: DVec2::new(0.25, -0.05),
                size: DVec2::new(0.03, 0.03),
                height: 0.02,
                yaw: 0.1,
            },
        ],
    };
    let setup = full();
    let a = run(&scene, &setup, Some(7));
    let b = run(&scene, &setup, Some(7));
    assert_eq!(a, b);
    assert_eq!(a.objects.len(), 2);
    // Sorted by x: the small box at x = 0.25 first.
    assert!(a.objects[0].center.x < a.objects[1].center.x);

    let t = robot_from_camera();
    let depth = scene.render(&setup.camera, &t);
    let mm: Vec<u16> = depth.iter().map(|d| (d * 1000.0).round() as u16).collect();
    let (w, h) = (setup.camera.width(), setup.camera.height());
    let metres = obstacles_from_depth(
        &DepthView::metres(w, h, &depth).unwrap(),
        &setup.camera,
        &t,
        &setup.options,
    )
    .unwrap();
    let millimetres = obstacles_from_depth(
        &DepthView::millimetres(w, h, &mm).unwrap(),
        &setup.camera,
        &t,
        &setup.options,
    )
    .unwrap();
    assert_eq!(metres.objects.len(), millimetres.objects.len());
    for (p, q) in metres.objects.iter().zip(&millimetres.objects) {
        assert!((p.center - q.center).length() < 2e-3, "{p:?} vs {q:?}");
    }
}

/// The occlusion extension grows each box away from the camera and keeps
/// what it covered.
#[test]
fn occlusion_extension_grows_away_from_the_camera() {
    let scene = Scene {
        table_z: 0.0,
        boxes: vec![one_box()],
    };
    let mut setup = full();
    let plain = run(&scene, &setup, None).objects.remove(0);
    setup.options.occlusion_extension_m = 0.03;
    let grown = run(&scene, &setup, None).objects.remove(0);
    let eye = robot_from_camera().translation().truncate();
    assert!(
        (grown.center.truncate() - eye).length() > (plain.center.truncate() - eye).length() + 0.01
    );
    let (u, v) = (
        plain.rotation * DVec3::X * plain.half_extents.x,
        plain.rotation * DVec3::Y * plain.half_extents.y,
    );
    for (s, t) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
        assert!(grown.contains_point(plain.center + u * s + v * t, 1e-9));
    }
    let growth = (grown.half_extents - plain.half_extents).truncate() * 2.0;
    // The growth is shared by the two axes, 3 cm along the view direction.
    assert!(growth.min_element() >= 0.0 && (growth.length() - 0.03).abs() < 0.03 * 0.3);
    assert_eq!(grown.half_extents.z, plain.half_extents.z);
}

/// A planner leaves out the object it grasps: only that box contains the
/// grasp point, with a margin.
#[test]
fn grasped_object_is_found_by_point() {
    let scene = Scene {
        table_z: 0.0,
        boxes: vec![
            one_box(),
            TrueBox {
                center: DVec2::new(0.3, -0.07),
                size: DVec2::new(0.03, 0.03),
                height: 0.05,
                yaw: 0.0,
            },
        ],
    };
    let world = run(&scene, &full(), None);
    let grasp = DVec3::new(0.3, 0.05, 0.04);
    let hits: Vec<&ObstacleBox> = world
        .boxes()
        .filter(|b| b.contains_point(grasp, 0.01))
        .collect();
    assert_eq!(hits.len(), 1, "{hits:#?}");
    assert!(hits[0].name.starts_with("depth/"));
}

// --- 6. Errors --------------------------------------------------------------

#[test]
fn all_zero_depth_names_the_counts() {
    let camera = camera_640();
    let depth = vec![0.0f32; 640 * 480];
    let view = DepthView::metres(640, 480, &depth).unwrap();
    let err = obstacles_from_depth(
        &view,
        &camera,
        &robot_from_camera(),
        &ObstacleOptions::default(),
    )
    .unwrap_err();
    assert_eq!(
        err,
        GeometryError::NoDepthInCrop {
            read: 320 * 240,
            valid: 0,
            stride: 2
        }
    );
    let text = err.to_string();
    assert!(
        text.contains("76800 pixels") && text.contains("0 had"),
        "{text}"
    );
}

#[test]
fn depth_outside_the_crop_is_no_depth_in_crop() {
    let scene = Scene {
        table_z: 0.0,
        boxes: Vec::new(),
    };
    let setup = Setup {
        options: ObstacleOptions {
            crop: WorkspaceCrop::new(DVec3::new(0.0, -0.4, 0.1), DVec3::new(0.7, 0.4, 0.4))
                .unwrap(),
            ..ObstacleOptions::default()
        },
        ..coarse()
    };
    let t = robot_from_camera();
    let depth = scene.render(&setup.camera, &t);
    let view = DepthView::metres(160, 120, &depth).unwrap();
    match obstacles_from_depth(&view, &setup.camera, &t, &setup.options) {
        Err(GeometryError::NoDepthInCrop { read, valid, .. }) => {
            // The default stride 2: every other pixel of every other row.
            assert_eq!(read, 80 * 60);
            assert!(valid > 2_500, "{valid}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn too_few_points_is_no_support() {
    let scene = Scene {
        table_z: 0.0,
        boxes: Vec::new(),
    };
    let setup = coarse();
    let t = robot_from_camera();
    let mut depth = scene.render(&setup.camera, &t);
    // Keep 20 table pixels only.
    for (i, d) in depth.iter_mut().enumerate() {
        if !(i % 160 == 80 && (60..80).contains(&(i / 160))) {
            *d = 0.0;
        }
    }
    let view = DepthView::metres(160, 120, &depth).unwrap();
    let err = obstacles_from_depth(&view, &setup.camera, &t, &setup.options).unwrap_err();
    assert!(
        matches!(
            err,
            GeometryError::NoSupportPlane {
                points: 20,
                best: 20,
                needed: 50,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("fewer than the 50 needed"),
        "{err}"
    );
}

#[test]
fn bad_options_name_the_option() {
    let camera = camera_640().rescaled(160, 120).unwrap();
    let depth = vec![0.5f32; 160 * 120];
    let view = DepthView::metres(160, 120, &depth).unwrap();
    let base = ObstacleOptions::default();
    let cases: Vec<(ObstacleOptions, &str)> = vec![
        (ObstacleOptions { stride: 0, ..base }, "stride"),
        (
            ObstacleOptions {
                min_points: 0,
                ..base
            },
            "min_points",
        ),
        (
            ObstacleOptions {
                min_support_points: 0,
                ..base
            },
            "min_support_points",
        ),
        (
            ObstacleOptions {
                min_height_m: 0.0,
                ..base
            },
            "min_height_m",
        ),
        (
            ObstacleOptions {
                cell_m: f64::NAN,
                ..base
            },
            "cell_m",
        ),
        (
            ObstacleOptions {
                cell_m: 1e-6,
                ..base
            },
            "cell_m",
        ),
        (
            ObstacleOptions {
                support_band_m: -1.0,
                ..base
            },
            "support_band_m",
        ),
        (
            ObstacleOptions {
                support_thickness_m: f64::INFINITY,
                ..base
            },
            "support_thickness_m",
        ),
        (
            ObstacleOptions {
                padding_m: -0.001,
                ..base
            },
            "padding_m",
        ),
        (
            ObstacleOptions {
                occlusion_extension_m: f64::NAN,
                ..base
            },
            "occlusion_extension_m",
        ),
    ];
    for (options, name) in cases {
        let err = obstacles_from_depth(&view, &camera, &robot_from_camera(), &options).unwrap_err();
        assert!(
            matches!(err, GeometryError::InvalidObstacleOption { name: n, .. } if n == name),
            "{name}: {err:?}"
        );
        assert!(err.to_string().contains(name), "{err}");
        assert!(options.validate().is_err());
    }
    assert!(base.validate().is_ok());

    for (min, max, axis) in [
        (DVec3::ZERO, DVec3::new(0.0, 1.0, 1.0), "x range"),
        (DVec3::ZERO, DVec3::new(1.0, -1.0, 1.0), "y range"),
        (DVec3::ZERO, DVec3::new(1.0, 1.0, f64::NAN), "z range"),
        (
            DVec3::new(0.0, f64::NEG_INFINITY, 0.0),
            DVec3::ONE,
            "y range",
        ),
    ] {
        let err = WorkspaceCrop::new(min, max).unwrap_err();
        assert!(
            matches!(err, GeometryError::InvalidWorkspaceCrop { .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains(axis), "{err}");
    }

    let wrong = DepthView::metres(160, 120, &depth).unwrap();
    assert!(matches!(
        obstacles_from_depth(&wrong, &camera_640(), &robot_from_camera(), &base),
        Err(GeometryError::DepthCameraSizeMismatch { .. })
    ));
}

/// The test camera is SimplerEnv's preset up to the roll the preset's
/// quaternion carries (image x nearly horizontal there).
#[test]
fn test_camera_matches_the_preset() {
    let preset = pvla_geometry::CameraPreset::simpler_env_3rd_view();
    assert_eq!(preset.camera, camera_640());
    let ours = robot_from_camera();
    let forward = |t: &RigidTransform| t.transform_vector(DVec3::Z);
    assert!(forward(&ours).angle_between(forward(&preset.robot_from_camera)) < 1e-3);
    assert!(ours.rotation_angle_to(&preset.robot_from_camera) < 0.1);
    assert!(ours.transform_vector(DVec3::X).z.abs() < 1e-12);
}
