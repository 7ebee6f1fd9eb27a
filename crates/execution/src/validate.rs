//! Checks on the values that cross an executor or world boundary.
//!
//! The host runs [`validate_request`] before a request leaves for a plugin,
//! and the SDK runs it again inside the plugin, so that an executor never
//! plans towards a NaN. [`validate_step`] runs on every answer the host
//! receives and every answer the SDK returns; [`validate_observation`],
//! [`validate_apply_report`] and [`validate_evaluation`] do the same for
//! what a world returns, so that malformed data is caught at the boundary
//! that produced it rather than in an episode record.

use std::collections::BTreeSet;

use pvla_interface::{
    ApplyReport, Evaluation, ExecuteOutcome, ExecuteRequest, ExecuteStep, ExecutionTimings,
    Failure, GraspPose, Observation, Pose, RobotState, SceneBox, SlotTarget,
};

use crate::ExecutionError;

/// How far a quaternion's norm may be from 1 before it is not a rotation.
const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// Refuses a request an executor cannot act on: a non-finite number anywhere
/// (targets, grasps, robot state, obstacles, camera), a normalized image
/// coordinate outside [0,1], a non-unit orientation, a heatmap or image whose
/// data does not match its size, a duplicate or empty slot name, a robot
/// state whose names and positions differ in length, or a step 0 without
/// an observation. The error names the slot and the field, with the
/// offending value.
pub fn validate_request(request: &ExecuteRequest) -> Result<(), ExecutionError> {
    let mut seen = BTreeSet::new();
    for (index, target) in request.targets.iter().enumerate() {
        validate_target(index, target)?;
        if !seen.insert(target.slot.as_str()) {
            return Err(invalid(format!(
                "slot `{}` appears twice (second at target {index})",
                target.slot
            )));
        }
    }
    robot_state(&request.robot, "robot").map_err(invalid)?;
    for obstacle in &request.collision.obstacles {
        scene_box(obstacle).map_err(invalid)?;
    }
    match &request.observation {
        Some(observation) => observation_fields(observation).map_err(invalid)?,
        None if request.step == 0 => {
            return Err(invalid(
                "step 0 carries no observation; the first request of an episode must".into(),
            ));
        }
        None => {}
    }
    Ok(())
}

fn validate_target(index: usize, target: &SlotTarget) -> Result<(), ExecutionError> {
    let slot = &target.slot;
    if slot.is_empty() {
        return Err(invalid(format!("target {index} has an empty slot name")));
    }
    if slot.contains('\0') || target.head.contains('\0') {
        return Err(invalid(format!(
            "target {index} (slot {slot:?}, head {:?}) contains a NUL byte",
            target.head
        )));
    }
    let field = |name: &str| format!("slot `{slot}` {name}");
    finite_all(&target.position, || field("position")).map_err(invalid)?;
    if let Some(q) = &target.orientation_xyzw {
        unit_quaternion(q, || field("orientation_xyzw")).map_err(invalid)?;
    }
    normalized_point(&target.image_point, || field("image_point"))?;
    if let Some(heatmap) = &target.heatmap {
        if heatmap.height == 0 || heatmap.width == 0 {
            return Err(invalid(format!(
                "slot `{slot}` heatmap is {}x{}, must be at least 1x1",
                heatmap.height, heatmap.width
            )));
        }
        let expected = heatmap.height.checked_mul(heatmap.width);
        if expected != Some(heatmap.data.len()) {
            return Err(invalid(format!(
                "slot `{slot}` heatmap is {}x{} but has {} values",
                heatmap.height,
                heatmap.width,
                heatmap.data.len()
            )));
        }
        if let Some((i, v)) = heatmap
            .data
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(invalid(format!(
                "slot `{slot}` heatmap value {i} (row {}, column {}) is {v}",
                i / heatmap.width,
                i % heatmap.width
            )));
        }
    }
    if let Some(waypoints) = &target.trajectory {
        for (i, waypoint) in waypoints.iter().enumerate() {
            normalized_point(waypoint, || field(&format!("trajectory[{i}]")))?;
        }
    }
    if let Some(grasp) = &target.grasp {
        grasp_pose(grasp, &field("grasp")).map_err(invalid)?;
    }
    Ok(())
}

/// Refuses an executor's answer that breaks the rules: a command that does
/// not `validate()`, a failure without `done` or with an empty reason, a
/// segment plan without a segment or status, or timings (the plans' solve
/// times too) that are not finite and >= 0.
pub fn validate_step(step: &ExecuteStep) -> Result<(), ExecutionError> {
    let bad = |m: String| Err(ExecutionError::InvalidOutcome(m));
    for (i, command) in step.commands.iter().enumerate() {
        if let Err(e) = command.validate() {
            return bad(format!("command {i} ({}): {e}", command.kind()));
        }
    }
    if let Some(failure) = &step.failure {
        if !step.done {
            return bad(format!(
                "failure (stage {}, reason {:?}) is set but done is false",
                failure.stage, failure.reason
            ));
        }
        failure_reason(failure).map_err(ExecutionError::InvalidOutcome)?;
    }
    for (i, plan) in step.plans.iter().enumerate() {
        if plan.segment.trim().is_empty() || plan.status.trim().is_empty() {
            return bad(format!(
                "plans[{i}] ({:?}, status {:?}) names no segment or no status",
                plan.segment, plan.status
            ));
        }
        non_negative(plan.solve_time_s, &format!("plans[{i}].solve_time_s"))
            .map_err(ExecutionError::InvalidOutcome)?;
    }
    timings(&step.timings).map_err(ExecutionError::InvalidOutcome)
}

/// Refuses an outcome that contradicts itself: `failure` present exactly when
/// `success` is false, finite non-negative timings, and a trajectory whose
/// rows match its joint names and hold finite numbers.
pub fn validate_outcome(outcome: &ExecuteOutcome) -> Result<(), ExecutionError> {
    let bad = |m: String| Err(ExecutionError::InvalidOutcome(m));
    success_and_failure(outcome.success, outcome.failure.as_ref())
        .map_err(ExecutionError::InvalidOutcome)?;
    timings(&outcome.timings).map_err(ExecutionError::InvalidOutcome)?;
    if let Some(trajectory) = &outcome.trajectory {
        if !trajectory.dt.is_finite() || trajectory.dt <= 0.0 {
            return bad(format!(
                "trajectory.dt is {}, must be finite and > 0",
                trajectory.dt
            ));
        }
        let joints = trajectory.joint_names.len();
        for (row, positions) in trajectory.positions.iter().enumerate() {
            if positions.len() != joints {
                return bad(format!(
                    "trajectory row {row} has {} positions for {joints} joint names",
                    positions.len()
                ));
            }
            if let Some((j, v)) = positions.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return bad(format!(
                    "trajectory row {row} joint `{}` is {v}",
                    trajectory.joint_names[j]
                ));
            }
        }
    }
    Ok(())
}

/// Refuses an observation whose buffers do not match their sizes (rgb
/// `width * height * 3` bytes, depth `width * height` floats, neither
/// empty), whose camera is not finite with positive focal lengths, or whose
/// robot state is inconsistent.
pub fn validate_observation(observation: &Observation) -> Result<(), ExecutionError> {
    observation_fields(observation).map_err(ExecutionError::InvalidOutcome)
}

/// Refuses an apply report with an inconsistent robot state or a world time
/// that is not finite and >= 0.
pub fn validate_apply_report(report: &ApplyReport) -> Result<(), ExecutionError> {
    robot_state(&report.robot, "robot").map_err(ExecutionError::InvalidOutcome)?;
    non_negative(report.time_s, "time_s").map_err(ExecutionError::InvalidOutcome)
}

/// Refuses an evaluation whose `failure` is not present exactly when
/// `success` is false, or whose time is not finite and >= 0.
pub fn validate_evaluation(evaluation: &Evaluation) -> Result<(), ExecutionError> {
    success_and_failure(evaluation.success, evaluation.failure.as_ref())
        .map_err(ExecutionError::InvalidOutcome)?;
    non_negative(evaluation.time_s, "time_s").map_err(ExecutionError::InvalidOutcome)
}

/// Refuses a grasp with a non-finite field or a negative width.
pub fn validate_grasp(grasp: &GraspPose) -> Result<(), ExecutionError> {
    grasp_pose(grasp, "grasp").map_err(ExecutionError::InvalidOutcome)
}

/// Refuses obstacle boxes with non-finite numbers, negative half extents or
/// a non-unit orientation.
pub fn validate_scene_boxes(boxes: &[SceneBox]) -> Result<(), ExecutionError> {
    boxes
        .iter()
        .try_for_each(scene_box)
        .map_err(ExecutionError::InvalidOutcome)
}

fn success_and_failure(success: bool, failure: Option<&Failure>) -> Result<(), String> {
    match (failure, success) {
        (Some(failure), true) => Err(format!(
            "success is true but failure is set (stage {}, reason {:?})",
            failure.stage, failure.reason
        )),
        (None, false) => Err("success is false but no failure is given".into()),
        (Some(failure), false) => failure_reason(failure),
        (None, true) => Ok(()),
    }
}

fn failure_reason(failure: &Failure) -> Result<(), String> {
    if failure.reason.trim().is_empty() {
        return Err(format!(
            "failure at stage {} has an empty reason",
            failure.stage
        ));
    }
    Ok(())
}

fn timings(timings: &ExecutionTimings) -> Result<(), String> {
    non_negative(timings.planning_s, "timings.planning_s")?;
    non_negative(timings.execution_s, "timings.execution_s")
}

fn non_negative(value: f64, what: &str) -> Result<(), String> {
    if !value.is_finite() || value < 0.0 {
        return Err(format!("{what} is {value}, must be finite and >= 0"));
    }
    Ok(())
}

fn robot_state(robot: &RobotState, what: &str) -> Result<(), String> {
    if robot.joint_names.len() != robot.positions.len() {
        return Err(format!(
            "{what} state has {} joint names but {} positions",
            robot.joint_names.len(),
            robot.positions.len()
        ));
    }
    for (name, &value) in robot.joint_names.iter().zip(&robot.positions) {
        if !value.is_finite() {
            return Err(format!("{what} joint `{name}` position is {value}"));
        }
    }
    if let Some(Pose {
        position,
        orientation_xyzw,
    }) = &robot.end_effector
    {
        finite_all(position, || format!("{what} end_effector.position"))?;
        unit_quaternion(orientation_xyzw, || {
            format!("{what} end_effector.orientation_xyzw")
        })?;
    }
    Ok(())
}

fn scene_box(obstacle: &SceneBox) -> Result<(), String> {
    let name = &obstacle.name;
    finite_all(&obstacle.center, || format!("obstacle `{name}` center"))?;
    finite_all(&obstacle.half_extents, || {
        format!("obstacle `{name}` half_extents")
    })?;
    if let Some((i, v)) = obstacle
        .half_extents
        .iter()
        .enumerate()
        .find(|(_, v)| **v < 0.0)
    {
        return Err(format!(
            "obstacle `{name}` half_extents[{i}] is negative ({v})"
        ));
    }
    unit_quaternion(&obstacle.orientation_xyzw, || {
        format!("obstacle `{name}` orientation_xyzw")
    })
}

fn grasp_pose(grasp: &GraspPose, what: &str) -> Result<(), String> {
    finite_all(&grasp.position, || format!("{what}.position"))?;
    finite_all(&grasp.closing_axis, || format!("{what}.closing_axis"))?;
    if let Some(centre) = &grasp.object_centre {
        finite_all(centre, || format!("{what}.object_centre"))?;
    }
    for (name, value) in [
        ("yaw", grasp.yaw),
        ("object_width_m", grasp.object_width_m),
        ("opening_m", grasp.opening_m),
        ("support_z", grasp.support_z),
        ("surface_z", grasp.surface_z),
    ] {
        if !value.is_finite() {
            return Err(format!("{what}.{name} is {value}"));
        }
    }
    for (name, value) in [
        ("object_width_m", grasp.object_width_m),
        ("opening_m", grasp.opening_m),
    ] {
        if value < 0.0 {
            return Err(format!("{what}.{name} is {value}, must be >= 0"));
        }
    }
    Ok(())
}

fn observation_fields(observation: &Observation) -> Result<(), String> {
    observation
        .rgb
        .validate()
        .map_err(|e| format!("observation rgb: {e}"))?;
    if let Some(depth) = &observation.depth {
        let want = depth.width as usize * depth.height as usize;
        if depth.width == 0 || depth.height == 0 || depth.data.len() != want {
            return Err(format!(
                "observation depth is {}x{} but has {} values",
                depth.width,
                depth.height,
                depth.data.len()
            ));
        }
    }
    let camera = &observation.camera;
    for (name, value) in [
        ("fx", camera.fx),
        ("fy", camera.fy),
        ("cx", camera.cx),
        ("cy", camera.cy),
    ] {
        if !value.is_finite() {
            return Err(format!("observation camera.{name} is {value}"));
        }
    }
    if camera.fx <= 0.0 || camera.fy <= 0.0 {
        return Err(format!(
            "observation camera focal lengths fx {} fy {} must be > 0",
            camera.fx, camera.fy
        ));
    }
    finite_all(&camera.robot_from_camera_translation, || {
        "observation camera.robot_from_camera_translation".into()
    })?;
    unit_quaternion(&camera.robot_from_camera_rotation_xyzw, || {
        "observation camera.robot_from_camera_rotation_xyzw".into()
    })?;
    robot_state(&observation.robot, "observation robot")
}

fn invalid(message: String) -> ExecutionError {
    ExecutionError::InvalidRequest(message)
}

fn finite_all(values: &[f64], what: impl Fn() -> String) -> Result<(), String> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((i, v)) => Err(format!("{}[{i}] is {v}", what())),
        None => Ok(()),
    }
}

fn normalized_point(point: &[f64; 2], what: impl Fn() -> String) -> Result<(), ExecutionError> {
    finite_all(point, &what).map_err(invalid)?;
    match point
        .iter()
        .enumerate()
        .find(|(_, v)| !(0.0..=1.0).contains(*v))
    {
        Some((i, v)) => Err(invalid(format!(
            "{}[{i}] is {v}, outside the normalized range [0, 1]",
            what()
        ))),
        None => Ok(()),
    }
}

fn unit_quaternion(q: &[f64; 4], what: impl Fn() -> String) -> Result<(), String> {
    finite_all(q, &what)?;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(format!(
            "{} {q:?} has norm {norm}, not a unit quaternion",
            what()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use pvla_interface::{
        CollisionWorld, Command, EndEffectorDeltas, FailureStage, GeometryKind, GraspSource,
        Heatmap, SegmentPlan,
    };

    use super::*;

    fn target(slot: &str) -> SlotTarget {
        SlotTarget {
            slot: slot.into(),
            head: "pointing".into(),
            kind: GeometryKind::Point,
            position: [0.3, 0.0, 0.05],
            orientation_xyzw: Some([0.0, 0.0, 0.0, 1.0]),
            image_point: [0.5, 0.25],
            heatmap: None,
            trajectory: None,
            grasp: None,
        }
    }

    fn request(targets: Vec<SlotTarget>) -> ExecuteRequest {
        ExecuteRequest {
            step: 1,
            targets,
            robot: RobotState::default(),
            observation: None,
            collision: CollisionWorld::empty(),
        }
    }

    fn refusal(request: &ExecuteRequest) -> String {
        match validate_request(request) {
            Err(ExecutionError::InvalidRequest(m)) => m,
            other => panic!("expected InvalidRequest, got {other:?}"),
        }
    }

    #[test]
    fn a_finite_request_passes() {
        validate_request(&request(vec![target("pick"), target("place")])).unwrap();
    }

    #[test]
    fn step_zero_needs_an_observation() {
        let mut r = request(vec![target("pick")]);
        r.step = 0;
        assert!(refusal(&r).contains("step 0 carries no observation"));
    }

    #[test]
    fn nan_position_names_slot_and_field() {
        let mut place = target("place");
        place.position[2] = f64::NAN;
        let message = refusal(&request(vec![target("pick"), place]));
        assert!(
            message.contains("slot `place` position[2] is NaN"),
            "{message}"
        );
    }

    #[test]
    fn infinite_image_point_and_orientation_are_refused() {
        let mut pick = target("pick");
        pick.image_point[0] = f64::INFINITY;
        assert!(refusal(&request(vec![pick])).contains("image_point[0] is inf"));
        let mut pick = target("pick");
        pick.orientation_xyzw = Some([0.0, f64::NEG_INFINITY, 0.0, 1.0]);
        assert!(refusal(&request(vec![pick])).contains("orientation_xyzw[1] is -inf"));
    }

    #[test]
    fn grasp_fields_are_checked() {
        let mut pick = target("pick");
        pick.grasp = Some(GraspPose {
            position: [0.3, 0.0, 0.02],
            closing_axis: [0.0, 1.0, 0.0],
            yaw: 0.0,
            object_width_m: 0.03,
            opening_m: f64::NAN,
            support_z: 0.0,
            surface_z: 0.04,
            source: GraspSource::Perception,
            object_centre: None,
        });
        assert!(refusal(&request(vec![pick])).contains("slot `pick` grasp.opening_m is NaN"));
    }

    #[test]
    fn heatmap_shape_and_values_are_checked() {
        let mut pick = target("pick");
        pick.heatmap = Some(Heatmap {
            height: 2,
            width: 2,
            data: vec![0.0, 1.0, f32::NAN, 0.0],
        });
        assert!(refusal(&request(vec![pick.clone()])).contains("row 1, column 0"));
        pick.heatmap = Some(Heatmap {
            height: 2,
            width: 3,
            data: vec![0.0; 4],
        });
        assert!(refusal(&request(vec![pick])).contains("2x3 but has 4 values"));
    }

    #[test]
    fn duplicate_slots_and_out_of_range_points_are_refused() {
        assert!(refusal(&request(vec![target("pick"), target("pick")])).contains("twice"));
        let mut pick = target("pick");
        pick.trajectory = Some(vec![[0.1, 0.2], [1.5, 0.2]]);
        assert!(refusal(&request(vec![pick])).contains("trajectory[1][0] is 1.5"));
    }

    #[test]
    fn robot_state_is_checked() {
        let mut r = request(vec![target("pick")]);
        r.robot = RobotState {
            joint_names: vec!["waist".into()],
            positions: vec![f64::NAN],
            end_effector: None,
        };
        assert!(refusal(&r).contains("joint `waist` position is NaN"));
        r.robot = RobotState {
            joint_names: vec![],
            positions: vec![],
            end_effector: Some(Pose {
                position: [0.0; 3],
                orientation_xyzw: [0.0, 0.0, 0.0, 2.0],
            }),
        };
        assert!(refusal(&r).contains("end_effector.orientation_xyzw"));
    }

    #[test]
    fn steps_are_checked() {
        let ok = ExecuteStep {
            commands: vec![Command::EndEffectorDeltas(EndEffectorDeltas {
                rate_hz: 5.0,
                actions: vec![[0.0; 7]],
            })],
            done: false,
            failure: None,
            timings: ExecutionTimings::default(),
            plans: Vec::new(),
            observe_next: false,
        };
        validate_step(&ok).unwrap();
        let mut failing = ok.clone();
        failing.failure = Some(Failure {
            stage: FailureStage::Planning,
            reason: "unreachable".into(),
        });
        let err = validate_step(&failing).unwrap_err().to_string();
        assert!(err.contains("done is false"), "{err}");
        failing.done = true;
        validate_step(&failing).unwrap();
        let mut nan = ok.clone();
        nan.commands = vec![Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]],
        })];
        let err = validate_step(&nan).unwrap_err().to_string();
        assert!(err.contains("command 0 (end_effector_deltas)"), "{err}");
        let mut negative = ok.clone();
        negative.timings.planning_s = -1.0;
        let err = validate_step(&negative).unwrap_err().to_string();
        assert!(err.contains("timings.planning_s is -1"), "{err}");
        let mut planned = ok;
        planned.plans = vec![SegmentPlan {
            segment: "approach".into(),
            status: "IK Fail".into(),
            solve_time_s: 0.2,
        }];
        validate_step(&planned).unwrap();
        planned.plans[0].solve_time_s = f64::NAN;
        let err = validate_step(&planned).unwrap_err().to_string();
        assert!(err.contains("plans[0].solve_time_s is NaN"), "{err}");
        planned.plans[0].solve_time_s = 0.2;
        planned.plans[0].status = " ".into();
        let err = validate_step(&planned).unwrap_err().to_string();
        assert!(
            err.contains("plans[0]") && err.contains("no status"),
            "{err}"
        );
    }

    #[test]
    fn evaluations_and_outcomes_are_consistent() {
        let ok = Evaluation {
            success: true,
            failure: None,
            facts: Default::default(),
            time_s: 1.0,
        };
        validate_evaluation(&ok).unwrap();
        let mut failed_without_reason = ok.clone();
        failed_without_reason.success = false;
        assert!(validate_evaluation(&failed_without_reason).is_err());
        let outcome = ExecuteOutcome {
            success: true,
            failure: Some(Failure {
                stage: FailureStage::Planning,
                reason: "unreachable".into(),
            }),
            trajectory: None,
            timings: ExecutionTimings::default(),
        };
        assert!(validate_outcome(&outcome).is_err());
    }
}
