//! pvla-motion timings: IK solve time and planning time per pick-and-place
//! segment (WidowX 250s), with and without an obstacle in the way.
#![allow(clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use glam::DVec3;
use pointing_vla::motion::{
    IkOptions, IkTarget, OrientedBox, PlanMethod, PlanOptions, PlanStatus, Planner, RobotModel, ik,
};
use std::hint::black_box;

const SIMPLER_ENV_INITIAL: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];

fn configuration_above(model: &RobotModel, position: DVec3) -> Vec<f64> {
    ik::solve(
        model,
        &IkTarget::top_down(position),
        &SIMPLER_ENV_INITIAL,
        &[],
        &IkOptions::default(),
    )
    .unwrap()
    .solution()
    .expect("reachable")
    .q
    .clone()
}

fn bench_ik(c: &mut Criterion) {
    let model = RobotModel::wx250s();
    let options = IkOptions::default();
    let mut group = c.benchmark_group("ik");
    let top_down = IkTarget::top_down(DVec3::new(0.3, 0.1, 0.05));
    group.bench_function("top_down_from_initial", |b| {
        b.iter(|| {
            ik::solve(
                &model,
                black_box(&top_down),
                &SIMPLER_ENV_INITIAL,
                &[],
                &options,
            )
            .unwrap()
        })
    });
    let pose = model
        .end_effector_pose(&[0.8, 0.4, -0.3, 0.5, 0.9, -0.6])
        .unwrap();
    let full = IkTarget::pose(pose);
    group.bench_function("full_pose_from_retract", |b| {
        b.iter(|| ik::solve(&model, black_box(&full), &model.retract, &[], &options).unwrap())
    });
    group.finish();
}

fn bench_plan(c: &mut Criterion) {
    let model = RobotModel::wx250s();
    let above_pick = DVec3::new(0.3, -0.15, 0.12);
    let above_place = DVec3::new(0.3, 0.15, 0.12);
    let start = configuration_above(&model, above_pick);
    let table = OrientedBox::axis_aligned(
        "table",
        DVec3::new(0.3, 0.0, -0.02),
        DVec3::new(0.4, 0.5, 0.02),
    )
    .unwrap();
    // A tall object between pick and place, e.g. the basket's rim.
    let wall = OrientedBox::axis_aligned(
        "wall",
        DVec3::new(0.3, 0.0, 0.08),
        DVec3::new(0.08, 0.015, 0.08),
    )
    .unwrap();

    let mut free = Planner::new(model.clone(), PlanOptions::default()).unwrap();
    free.set_obstacles(vec![table.clone()]);
    let mut blocked = free.clone();
    blocked.set_obstacles(vec![table.clone(), wall]);
    let transfer = IkTarget::top_down(above_place);

    // The benchmarked segments must be the ones they claim to be.
    let plan = free.plan_to_pose(&start, &transfer).unwrap();
    assert_eq!(plan.method, Some(PlanMethod::StraightLine), "{plan:?}");
    let plan = blocked.plan_to_pose(&start, &transfer).unwrap();
    assert_eq!(plan.method, Some(PlanMethod::TrajOpt), "{plan:?}");
    let descend = IkTarget::top_down(DVec3::new(0.3, -0.15, 0.02));
    let plan = free.plan_cartesian(&start, &descend).unwrap();
    assert_eq!(plan.status, PlanStatus::Success, "{plan:?}");

    let mut group = c.benchmark_group("plan_segment");
    group.bench_function("transfer_free_space", |b| {
        b.iter(|| free.plan_to_pose(black_box(&start), &transfer).unwrap())
    });
    group.bench_function("transfer_over_obstacle", |b| {
        b.iter(|| blocked.plan_to_pose(black_box(&start), &transfer).unwrap())
    });
    group.bench_function("approach_from_initial", |b| {
        b.iter(|| {
            free.plan_to_pose(
                black_box(&SIMPLER_ENV_INITIAL),
                &IkTarget::top_down(above_pick),
            )
            .unwrap()
        })
    });
    group.bench_function("cartesian_descend_10cm", |b| {
        b.iter(|| free.plan_cartesian(black_box(&start), &descend).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench_ik, bench_plan);
criterion_main!(benches);
