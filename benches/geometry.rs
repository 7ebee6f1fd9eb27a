//! Back-projection speed: a full 640x480 depth image to a robot-frame point
//! cloud and a single point, next to a plain copy of the same depth image
//! (the floor any per-pixel pass pays) measured in the same run; and the
//! grasp computed from a 640x480 depth image and a PICK point, and the
//! collision world (support + object boxes) built from the same image.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pointing_vla::geometry::glam::DVec3;
use pointing_vla::geometry::{
    CameraPreset, DepthLookup, DepthPolicy, DepthRange, DepthView, GraspOptions, GraspTarget,
    NormalizedPoint, ObstacleOptions, PointCloud, compute_grasp, lift, lift_depth_image_into,
    obstacles_from_depth,
};

/// The table plane (robot z = 0) as the SimplerEnv camera sees it, with a
/// hole every 37 pixels so the validity test is exercised.
fn table_depth(preset: &CameraPreset) -> Vec<f32> {
    let cam = preset.camera;
    let t = preset.robot_from_camera;
    let mut depth = Vec::with_capacity((cam.width() * cam.height()) as usize);
    for v in 0..cam.height() {
        for u in 0..cam.width() {
            let ray = DVec3::new(
                (f64::from(u) - cam.cx()) / cam.fx(),
                (f64::from(v) - cam.cy()) / cam.fy(),
                1.0,
            );
            let down = t.transform_vector(ray).z;
            let d = if down < 0.0 {
                -t.translation().z / down
            } else {
                0.0
            };
            depth.push(d as f32);
        }
    }
    for d in depth.iter_mut().step_by(37) {
        *d = 0.0;
    }
    depth
}

fn bench_depth_image(c: &mut Criterion) {
    let preset = CameraPreset::simpler_env_3rd_view();
    let (w, h) = (preset.camera.width(), preset.camera.height());
    let depth_m = table_depth(&preset);
    let depth_mm: Vec<u16> = depth_m
        .iter()
        .map(|d| (d * 1000.0).round() as u16)
        .collect();
    let range = DepthRange::new(0.1, 5.0).unwrap();
    let mut cloud = PointCloud::new();
    let mut copy = vec![0.0f32; depth_m.len()];

    let mut group = c.benchmark_group("depth_image_640x480");
    group.throughput(Throughput::Elements(u64::from(w * h)));
    group.bench_function("memcpy_f32", |b| {
        b.iter(|| {
            copy.copy_from_slice(black_box(&depth_m));
            black_box(&copy);
        })
    });
    group.bench_function("lift_metres_f32", |b| {
        let view = DepthView::metres(w, h, &depth_m).unwrap();
        b.iter(|| {
            lift_depth_image_into(
                black_box(&view),
                &preset.camera,
                &preset.robot_from_camera,
                &range,
                &mut cloud,
            )
            .unwrap();
            black_box(cloud.len())
        })
    });
    group.bench_function("lift_millimetres_u16", |b| {
        let view = DepthView::millimetres(w, h, &depth_mm).unwrap();
        b.iter(|| {
            lift_depth_image_into(
                black_box(&view),
                &preset.camera,
                &preset.robot_from_camera,
                &range,
                &mut cloud,
            )
            .unwrap();
            black_box(cloud.len())
        })
    });
    group.finish();

    let view = DepthView::metres(w, h, &depth_m).unwrap();
    let exact = DepthPolicy::new(DepthLookup::Exact, range);
    let window = DepthPolicy::new(DepthLookup::exact_or_window_median(5).unwrap(), range);
    // Pixel (col 370, row 296) is a hole (index divisible by 37): the
    // fallback policy takes the window median there.
    let hole = NormalizedPoint::new(370.0 / 639.0, 296.0 / 479.0).unwrap();
    let valid = NormalizedPoint::new(0.5, 0.7).unwrap();
    let mut group = c.benchmark_group("lift_single_point");
    group.throughput(Throughput::Elements(1));
    group.bench_function("exact", |b| {
        b.iter(|| {
            lift(
                black_box(valid),
                &view,
                &preset.camera,
                &preset.robot_from_camera,
                &exact,
            )
            .unwrap()
        })
    });
    group.bench_function("window_median_5x5_fallback", |b| {
        b.iter(|| {
            lift(
                black_box(hole),
                &view,
                &preset.camera,
                &preset.robot_from_camera,
                &window,
            )
            .unwrap()
        })
    });
    group.finish();
}

/// A 4.5 x 2 x 3 cm block at (0.3, 0.05) on the table (robot z = 0), seen
/// by the SimplerEnv camera, the PICK point at its top-face centre.
fn bench_grasp(c: &mut Criterion) {
    let preset = CameraPreset::simpler_env_3rd_view();
    let (cam, t) = (preset.camera, preset.robot_from_camera);
    let (w, h) = (cam.width(), cam.height());
    let mut depth = table_depth(&preset);
    let (lo, hi) = (
        DVec3::new(0.2775, 0.04, 0.0),
        DVec3::new(0.3225, 0.06, 0.03),
    );
    for v in 0..h {
        for u in 0..w {
            let o = t.translation();
            let ray = t.transform_vector(DVec3::new(
                (f64::from(u) - cam.cx()) / cam.fx(),
                (f64::from(v) - cam.cy()) / cam.fy(),
                1.0,
            ));
            // Slab test against the axis-aligned block.
            let (mut near, mut far) = (0.0f64, f64::INFINITY);
            for k in 0..3 {
                let (a, b) = ((lo[k] - o[k]) / ray[k], (hi[k] - o[k]) / ray[k]);
                near = near.max(a.min(b));
                far = far.min(a.max(b));
            }
            let index = (v * w + u) as usize;
            if near <= far && depth[index] > 0.0 {
                depth[index] = near as f32;
            }
        }
    }
    let view = DepthView::metres(w, h, &depth).unwrap();
    let top = cam
        .project(t.inverse().transform_point(DVec3::new(0.3, 0.05, 0.03)))
        .unwrap();
    let target = GraspTarget::new(top.to_normalized(w, h).unwrap());
    let options = GraspOptions::default();
    let mut group = c.benchmark_group("grasp");
    group.throughput(Throughput::Elements(1));
    group.bench_function("compute_grasp on a 640x480 depth image", |b| {
        b.iter(|| compute_grasp(black_box(&view), &cam, &t, &target, &options).unwrap())
    });
    group.finish();
}

/// The table (robot z = 0) with three yawed boxes on it, ray cast per pixel:
/// (centre x, centre y, half x, half y, height, yaw).
fn tabletop_depth(preset: &CameraPreset) -> Vec<f32> {
    let boxes = [
        (0.25, -0.05, 0.03, 0.015, 0.04, 0.5),
        (0.35, 0.10, 0.02, 0.02, 0.06, -0.3),
        (0.42, -0.12, 0.04, 0.025, 0.02, 1.2),
    ];
    let cam = preset.camera;
    let t = preset.robot_from_camera;
    let origin = t.translation();
    let mut depth = Vec::with_capacity((cam.width() * cam.height()) as usize);
    for v in 0..cam.height() {
        for u in 0..cam.width() {
            let ray = DVec3::new(
                (f64::from(u) - cam.cx()) / cam.fx(),
                (f64::from(v) - cam.cy()) / cam.fy(),
                1.0,
            );
            let dir = t.transform_vector(ray);
            let mut best = if dir.z < 0.0 {
                -origin.z / dir.z
            } else {
                f64::INFINITY
            };
            for (x, y, hx, hy, h, yaw) in boxes {
                let (s, c) = f64::sin_cos(-yaw);
                let rotate = |p: DVec3| DVec3::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z);
                let o = rotate(origin - DVec3::new(x, y, h / 2.0));
                let d = rotate(dir);
                let half = DVec3::new(hx, hy, h / 2.0);
                let (a, b) = ((-half - o) / d, (half - o) / d);
                let enter = a.min(b).max_element();
                let exit = a.max(b).min_element();
                if enter <= exit && enter > 0.0 {
                    best = best.min(enter);
                }
            }
            depth.push(if best.is_finite() { best as f32 } else { 0.0 });
        }
    }
    depth
}

fn bench_obstacles(c: &mut Criterion) {
    let preset = CameraPreset::simpler_env_3rd_view();
    let (w, h) = (preset.camera.width(), preset.camera.height());
    let depth = tabletop_depth(&preset);
    let view = DepthView::metres(w, h, &depth).unwrap();
    let options = ObstacleOptions::default();
    let world =
        obstacles_from_depth(&view, &preset.camera, &preset.robot_from_camera, &options).unwrap();
    assert_eq!(world.objects.len(), 3, "{world:#?}");

    let mut group = c.benchmark_group("obstacles");
    group.throughput(Throughput::Elements(u64::from(w * h)));
    group.bench_function("obstacles_from_depth on a 640x480 depth image", |b| {
        b.iter(|| {
            obstacles_from_depth(
                black_box(&view),
                &preset.camera,
                &preset.robot_from_camera,
                &options,
            )
            .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_depth_image, bench_grasp, bench_obstacles);
criterion_main!(benches);
