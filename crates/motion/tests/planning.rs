//! Planner statuses, the wall detour, Cartesian lines and the fast path.
#![allow(clippy::unwrap_used)]

use glam::{DVec3, Vec3Swizzles};
use pvla_motion::{
    IkOptions, IkTarget, OrientedBox, PlanMethod, PlanOptions, PlanStatus, Planner, RobotModel, ik,
};

const SIMPLER_ENV_INITIAL: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];

fn planner(obstacles: Vec<OrientedBox>) -> Planner {
    let mut planner = Planner::new(RobotModel::wx250s(), PlanOptions::default()).unwrap();
    planner.set_obstacles(obstacles);
    planner
}

fn top_down_configuration(model: &RobotModel, position: DVec3) -> Vec<f64> {
    ik::solve(
        model,
        &IkTarget::top_down_yaw(position, position.y.atan2(position.x)),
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

/// Exact signed distance from every collision sphere to an axis-aligned box,
/// computed here from the link frames rather than with the crate's own
/// distance code.
fn min_sphere_aabb_distance(model: &RobotModel, q: &[f64], center: DVec3, half: DVec3) -> f64 {
    let fk = model.forward_kinematics(q).unwrap();
    model
        .spheres
        .iter()
        .map(|s| {
            let c = fk.link_frames[s.joint.unwrap()].transform_point3(s.center);
            let d = (c - center).abs() - half;
            let outside = d.max(DVec3::ZERO).length();
            let inside = d.max_element().min(0.0);
            outside + inside - s.radius
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn status_strings_are_curobos() {
    assert_eq!(PlanStatus::IkFail.to_string(), "IK Fail");
    assert_eq!(PlanStatus::TrajOptFail.to_string(), "TrajOpt Fail");
    assert_eq!(
        PlanStatus::StartColliding.to_string(),
        "Start state is colliding with world"
    );
    assert_eq!(
        PlanStatus::StartOutOfJointLimits.to_string(),
        "Start state is out of joint limits"
    );
    assert_eq!(PlanStatus::Success.to_string(), "Success");
    assert_eq!(
        serde_json::to_string(&PlanStatus::IkFail).unwrap(),
        "\"IK Fail\""
    );
}

#[test]
fn trajectory_goes_around_a_wall_the_straight_line_hits() {
    let model = RobotModel::wx250s();
    let start = top_down_configuration(&model, DVec3::new(0.3, -0.2, 0.1));
    let goal_position = DVec3::new(0.3, 0.2, 0.1);
    let wall_center = DVec3::new(0.3, 0.0, 0.1);
    let wall_half = DVec3::new(0.1, 0.01, 0.1);
    let wall = OrientedBox::axis_aligned("wall", wall_center, wall_half).unwrap();
    let planner = planner(vec![wall]);

    // The straight joint-space line to the IK goal passes through the wall.
    let goal_q = top_down_configuration(&model, goal_position);
    let straight_hits = (0..=100).any(|i| {
        let s = i as f64 / 100.0;
        let q: Vec<f64> = start
            .iter()
            .zip(&goal_q)
            .map(|(a, b)| a + s * (b - a))
            .collect();
        min_sphere_aabb_distance(&model, &q, wall_center, wall_half) < 0.0
    });
    assert!(straight_hits, "the test wall must block the straight line");

    let plan = planner
        .plan_to_pose(&start, &IkTarget::top_down(goal_position))
        .unwrap();
    assert_eq!(plan.status, PlanStatus::Success, "{plan:?}");
    assert_eq!(plan.method, Some(PlanMethod::TrajOpt));
    assert!(plan.interpolated_plan.len() > 10);
    assert_eq!(plan.interpolated_plan[0], start);
    for (t, q) in plan.interpolated_plan.iter().enumerate() {
        let d = min_sphere_aabb_distance(&model, q, wall_center, wall_half);
        assert!(d >= 0.0, "step {t} penetrates the wall by {}", -d);
        assert!(
            model.limit_violation(q, 1e-9).is_none(),
            "step {t} out of limits"
        );
    }
    // Velocity limits hold between interpolated steps.
    let dt = plan.interpolation_dt;
    for pair in plan.interpolated_plan.windows(2) {
        for (i, joint) in model.joints.iter().enumerate() {
            assert!((pair[1][i] - pair[0][i]).abs() <= joint.velocity * dt * (1.0 + 1e-9));
        }
    }
    let end = model
        .end_effector_pose(plan.final_configuration().unwrap())
        .unwrap();
    assert!((end.position - goal_position).length() < 1e-3);
    assert!((plan.motion_time - dt * (plan.interpolated_plan.len() - 1) as f64).abs() < 1e-9);
}

#[test]
fn free_space_uses_the_straight_line() {
    let model = RobotModel::wx250s();
    let planner = planner(Vec::new());
    let goal = DVec3::new(0.25, 0.1, 0.12);
    let plan = planner
        .plan_to_pose(&SIMPLER_ENV_INITIAL, &IkTarget::top_down(goal))
        .unwrap();
    assert_eq!(plan.status, PlanStatus::Success);
    assert_eq!(plan.method, Some(PlanMethod::StraightLine));
    let end = model
        .end_effector_pose(plan.final_configuration().unwrap())
        .unwrap();
    assert!((end.position - goal).length() < 1e-3);
    // Starts and ends at rest (smoothstep timing): the first step is tiny.
    let first = &plan.interpolated_plan;
    let step0 = first[1]
        .iter()
        .zip(&first[0])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let middle = first.len() / 2;
    let step_mid = first[middle + 1]
        .iter()
        .zip(&first[middle])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(step0 < 0.2 * step_mid);
}

#[test]
fn unreachable_goal_is_ik_fail() {
    let planner = planner(Vec::new());
    for target in [
        IkTarget::top_down(DVec3::new(1.5, 0.0, 0.2)),
        IkTarget::top_down(DVec3::new(0.0, 0.0, -0.45)),
    ] {
        let plan = planner.plan_to_pose(&SIMPLER_ENV_INITIAL, &target).unwrap();
        assert_eq!(plan.status, PlanStatus::IkFail, "{target:?}");
        assert!(plan.interpolated_plan.is_empty());
    }
}

#[test]
fn goal_inside_an_obstacle_is_ik_fail() {
    let block = OrientedBox::axis_aligned(
        "block",
        DVec3::new(0.3, 0.0, 0.05),
        DVec3::new(0.05, 0.05, 0.05),
    )
    .unwrap();
    let planner = planner(vec![block]);
    let plan = planner
        .plan_to_pose(
            &SIMPLER_ENV_INITIAL,
            &IkTarget::top_down(DVec3::new(0.3, 0.0, 0.05)),
        )
        .unwrap();
    assert_eq!(plan.status, PlanStatus::IkFail);
}

#[test]
fn start_in_collision_is_reported() {
    let model = RobotModel::wx250s();
    let ee = model
        .end_effector_pose(&SIMPLER_ENV_INITIAL)
        .unwrap()
        .position;
    // A box around the wrist at the start configuration.
    let wrist = model
        .forward_kinematics(&SIMPLER_ENV_INITIAL)
        .unwrap()
        .link_frames[4]
        .translation;
    let block = OrientedBox::axis_aligned("block", wrist, DVec3::splat(0.02)).unwrap();
    let planner = planner(vec![block]);
    let plan = planner
        .plan_to_pose(
            &SIMPLER_ENV_INITIAL,
            &IkTarget::top_down(ee + DVec3::new(0.0, 0.1, 0.0)),
        )
        .unwrap();
    assert_eq!(plan.status, PlanStatus::StartColliding);
}

#[test]
fn start_out_of_limits_is_reported() {
    let planner = planner(Vec::new());
    let mut start = SIMPLER_ENV_INITIAL;
    start[2] = 1.7; // elbow upper limit is 1.60570
    let plan = planner
        .plan_to_pose(&start, &IkTarget::top_down(DVec3::new(0.3, 0.0, 0.1)))
        .unwrap();
    assert_eq!(plan.status, PlanStatus::StartOutOfJointLimits);
}

#[test]
fn cartesian_descent_stays_on_the_vertical_line() {
    let model = RobotModel::wx250s();
    let above = DVec3::new(0.3, 0.05, 0.15);
    let start = top_down_configuration(&model, above);
    // The table top as an obstacle, 1 cm below the grasp height.
    let table = OrientedBox::axis_aligned(
        "table",
        DVec3::new(0.3, 0.0, -0.01),
        DVec3::new(0.5, 0.5, 0.01),
    )
    .unwrap();
    let planner = planner(vec![table]);
    let grasp = DVec3::new(0.3, 0.05, 0.02);
    let plan = planner
        .plan_cartesian(&start, &IkTarget::top_down(grasp))
        .unwrap();
    assert_eq!(plan.status, PlanStatus::Success, "{plan:?}");
    assert_eq!(plan.method, Some(PlanMethod::Cartesian));
    for q in &plan.interpolated_plan {
        let fk = model.forward_kinematics(q).unwrap();
        let p = fk.end_effector.translation;
        assert!((p.xy() - above.xy()).length() < 2e-3, "off the line: {p}");
        assert!(fk.end_effector.matrix3.x_axis.dot(DVec3::NEG_Z) > 0.999);
    }
    let end = model
        .end_effector_pose(plan.final_configuration().unwrap())
        .unwrap();
    assert!((end.position - grasp).length() < 1e-3);
}

#[test]
fn scene_boxes_convert_and_are_validated() {
    let mut planner = planner(Vec::new());
    let good = pvla_interface::SceneBox {
        name: "plate".into(),
        center: [0.3, 0.0, 0.01],
        half_extents: [0.05, 0.05, 0.01],
        orientation_xyzw: [0.0, 0.0, 0.3826834, 0.9238795],
    };
    planner.set_scene(std::slice::from_ref(&good)).unwrap();
    assert_eq!(planner.obstacles().len(), 1);
    let bad = pvla_interface::SceneBox {
        half_extents: [0.05, -0.05, 0.01],
        ..good
    };
    let err = planner.set_scene(&[bad]).unwrap_err().to_string();
    assert!(
        err.contains("plate") && err.contains("half extents"),
        "{err}"
    );
}

#[test]
fn wrong_joint_count_is_an_error() {
    let planner = planner(Vec::new());
    let err = planner
        .plan_to_pose(&[0.0; 5], &IkTarget::top_down(DVec3::new(0.3, 0.0, 0.1)))
        .unwrap_err()
        .to_string();
    assert!(err.contains("5") && err.contains("6"), "{err}");
}

#[test]
fn bad_options_are_errors_naming_the_option() {
    let err = Planner::new(
        RobotModel::wx250s(),
        PlanOptions {
            waypoints: 2,
            ..PlanOptions::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("waypoints") && err.contains('2'), "{err}");
    let err = Planner::new(
        RobotModel::wx250s(),
        PlanOptions {
            ik: IkOptions {
                damping: f64::NAN,
                ..IkOptions::default()
            },
            ..PlanOptions::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("damping") && err.contains("NaN"), "{err}");
}

#[test]
fn ik_goal_inside_an_obstacle_fails_only_because_of_it() {
    let model = RobotModel::wx250s();
    let goal = DVec3::new(0.3, 0.0, 0.05);
    let block = OrientedBox::axis_aligned("block", goal, DVec3::new(0.05, 0.05, 0.05)).unwrap();
    let outcome = ik::solve(
        &model,
        &IkTarget::top_down(goal),
        &SIMPLER_ENV_INITIAL,
        &[block],
        &IkOptions::default(),
    )
    .unwrap();
    match outcome {
        pvla_motion::IkOutcome::Failed(f) => assert!(!f.beyond_reach),
        pvla_motion::IkOutcome::Solved(s) => panic!("solved inside the block: {s:?}"),
    }
    // The same target without the block is reachable: the obstacle made it fail.
    let free = ik::solve(
        &model,
        &IkTarget::top_down(goal),
        &SIMPLER_ENV_INITIAL,
        &[],
        &IkOptions::default(),
    )
    .unwrap();
    assert!(free.solution().is_some());
}
