//! Forward kinematics against REFERENCE.md section 3, the Jacobian against
//! finite differences, and IK on random reachable poses.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use pvla_motion::{IkOptions, IkOutcome, IkTarget, OrientationTarget, Pose, RobotModel, ik};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const SIMPLER_ENV_INITIAL: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];

#[test]
fn fk_at_zero_matches_reference() {
    let model = RobotModel::wx250s();
    let pose = model.end_effector_pose(&[0.0; 6]).unwrap();
    let expected = DVec3::new(0.45833, 0.0, 0.36065);
    assert!(
        (pose.position - expected).abs().max_element() < 1e-4,
        "{}",
        pose.position
    );
}

/// REFERENCE.md gives this position to five decimals, and it holds to the same
/// 1e-4 m as the q = 0 vector. "Pointing down" is only approximate: the pitch
/// joints sum to 0.0399 + 0.2224 + 1.3652 = 1.6275 rad, 3.26 degrees past
/// vertical, so the tool x-axis is checked to lie within 5 degrees of -z (and
/// more than 3, so a frame error that happened to make it exact would show).
#[test]
fn fk_at_simpler_env_initial_matches_reference() {
    let model = RobotModel::wx250s();
    let fk = model.forward_kinematics(&SIMPLER_ENV_INITIAL).unwrap();
    let p = fk.end_effector.translation;
    let expected = DVec3::new(0.29207, -0.00609, 0.13532);
    assert!((p - expected).abs().max_element() < 1e-4, "{p}");
    let tool_x = fk.end_effector.matrix3.x_axis;
    let angle = tool_x.dot(DVec3::NEG_Z).acos().to_degrees();
    assert!(
        angle > 3.0 && angle < 5.0,
        "tool x-axis {tool_x} is {angle} deg from down"
    );
}

#[test]
fn link_frames_follow_the_chain() {
    let model = RobotModel::wx250s();
    let fk = model.forward_kinematics(&[0.0; 6]).unwrap();
    assert_eq!(fk.link_frames.len(), 6);
    // The elbow frame at q = 0 sits at (0.04975, 0, 0.072 + 0.03865 + 0.25).
    let elbow = fk.link_frames[2].translation;
    assert!((elbow - DVec3::new(0.04975, 0.0, 0.36065)).length() < 1e-12);
}

#[test]
fn jacobian_matches_finite_differences() {
    let model = RobotModel::wx250s();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..20 {
        let q = model.random_configuration(&mut rng);
        let jac = model.jacobian(&q).unwrap();
        let base = model.end_effector_pose(&q).unwrap();
        let h = 1e-6;
        for j in 0..6 {
            let mut qh = q.clone();
            qh[j] += h;
            let moved = model.end_effector_pose(&qh).unwrap();
            let dp = (moved.position - base.position) / h;
            assert!((dp - jac.linear[j]).length() < 1e-5, "joint {j}");
            let dr = (moved.orientation * base.orientation.inverse()).to_scaled_axis() / h;
            assert!((dr - jac.angular[j]).length() < 1e-5, "joint {j}");
        }
    }
}

#[test]
fn ik_reaches_200_random_reachable_poses() {
    let model = RobotModel::wx250s();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let options = IkOptions::default();
    let mut failures = Vec::new();
    for i in 0..200 {
        let q_true = model.random_configuration(&mut rng);
        let goal = model.end_effector_pose(&q_true).unwrap();
        let outcome =
            ik::solve(&model, &IkTarget::pose(goal), &model.retract, &[], &options).unwrap();
        match outcome {
            IkOutcome::Solved(s) => {
                let reached = model.end_effector_pose(&s.q).unwrap();
                let dp = (reached.position - goal.position).length();
                let da = reached
                    .orientation
                    .angle_between(goal.orientation)
                    .to_degrees();
                assert!(dp < 1e-3 && da < 1.0, "pose {i}: {dp} m, {da} deg");
                assert!(model.limit_violation(&s.q, 1e-9).is_none());
            }
            IkOutcome::Failed(f) => failures.push((i, f)),
        }
    }
    assert!(
        failures.is_empty(),
        "{} failures: {failures:?}",
        failures.len()
    );
}

#[test]
fn ik_top_down_free_yaw_points_the_tool_down() {
    let model = RobotModel::wx250s();
    let target = IkTarget::top_down(DVec3::new(0.3, 0.1, 0.05));
    let outcome = ik::solve(
        &model,
        &target,
        &SIMPLER_ENV_INITIAL,
        &[],
        &IkOptions::default(),
    )
    .unwrap();
    let s = outcome.solution().expect("reachable top-down pose");
    let fk = model.forward_kinematics(&s.q).unwrap();
    assert!((fk.end_effector.translation - target.position).length() < 1e-3);
    assert!(fk.end_effector.matrix3.x_axis.dot(DVec3::NEG_Z) > 1.0_f64.to_radians().cos());
}

#[test]
fn ik_top_down_with_yaw_reaches_that_orientation() {
    let model = RobotModel::wx250s();
    for yaw in [-1.0, 0.0, 0.7] {
        let target = IkTarget::top_down_yaw(DVec3::new(0.32, -0.05, 0.08), yaw);
        let s = ik::solve(
            &model,
            &target,
            &SIMPLER_ENV_INITIAL,
            &[],
            &IkOptions::default(),
        )
        .unwrap()
        .solution()
        .cloned()
        .expect("reachable");
        let reached = model.end_effector_pose(&s.q).unwrap();
        let goal = OrientationTarget::top_down_orientation(yaw);
        assert!(
            reached.orientation.angle_between(goal).to_degrees() < 1.0,
            "yaw {yaw}"
        );
    }
}

#[test]
fn ik_beyond_reach_fails_without_iterating() {
    let model = RobotModel::wx250s();
    let target = IkTarget::pose(Pose::new(DVec3::new(2.0, 0.0, 0.3), glam::DQuat::IDENTITY));
    match ik::solve(&model, &target, &[0.0; 6], &[], &IkOptions::default()).unwrap() {
        IkOutcome::Failed(f) => {
            assert!(f.beyond_reach);
            assert_eq!(f.iterations, 0);
        }
        IkOutcome::Solved(s) => panic!("solved an unreachable pose: {s:?}"),
    }
}

#[test]
fn ik_within_reach_but_infeasible_fails_in_bounded_iterations() {
    let model = RobotModel::wx250s();
    // Inside the reach bound but straight below the base, under the table.
    let target = IkTarget::top_down(DVec3::new(0.0, 0.0, -0.45));
    let options = IkOptions::default();
    match ik::solve(&model, &target, &[0.0; 6], &[], &options).unwrap() {
        IkOutcome::Failed(f) => {
            assert_eq!(f.starts_tried, options.restarts);
            assert!(f.iterations <= options.restarts * options.max_iterations);
            assert!(f.best_position_error > 1e-3);
        }
        IkOutcome::Solved(s) => panic!("solved an unreachable pose: {s:?}"),
    }
}
