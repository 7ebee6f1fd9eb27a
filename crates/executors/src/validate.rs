//! Checks on the values that cross an executor boundary.
//!
//! The host runs [`validate_request`] before a request leaves for a plugin,
//! and the SDK runs it again inside the plugin, so that an executor never
//! plans towards a NaN. [`validate_outcome`] runs on every outcome the host
//! receives and every outcome the SDK returns, so that a malformed outcome is
//! caught at the boundary that produced it rather than in an episode record.

use std::collections::BTreeSet;

use pvla_contracts::{ExecuteOutcome, ExecuteRequest, SlotTarget};

use crate::ExecutorError;

/// How far a quaternion's norm may be from 1 before it is not a rotation.
const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// Refuses a request an executor cannot act on: a non-finite number anywhere,
/// a normalized image coordinate outside [0,1], a non-unit orientation, a
/// heatmap whose data does not match its size, a duplicate or empty slot
/// name, or a robot state whose names and positions differ in length.
/// The error names the slot and the field, with the offending value.
pub fn validate_request(request: &ExecuteRequest) -> Result<(), ExecutorError> {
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
    let robot = &request.robot;
    if robot.joint_names.len() != robot.positions.len() {
        return Err(invalid(format!(
            "robot state has {} joint names but {} positions",
            robot.joint_names.len(),
            robot.positions.len()
        )));
    }
    for (name, &value) in robot.joint_names.iter().zip(&robot.positions) {
        if !value.is_finite() {
            return Err(invalid(format!("robot joint `{name}` position is {value}")));
        }
    }
    for obstacle in &request.scene.obstacles {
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
            return Err(invalid(format!(
                "obstacle `{name}` half_extents[{i}] is negative ({v})"
            )));
        }
        unit_quaternion(&obstacle.orientation_xyzw, || {
            format!("obstacle `{name}` orientation_xyzw")
        })?;
    }
    Ok(())
}

fn validate_target(index: usize, target: &SlotTarget) -> Result<(), ExecutorError> {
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
    finite_all(&target.position, || field("position"))?;
    if let Some(q) = &target.orientation_xyzw {
        unit_quaternion(q, || field("orientation_xyzw"))?;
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
    Ok(())
}

/// Refuses an outcome that contradicts itself: `failure` present exactly when
/// `success` is false, finite non-negative timings, and a trajectory whose
/// rows match its joint names and hold finite numbers.
pub fn validate_outcome(outcome: &ExecuteOutcome) -> Result<(), ExecutorError> {
    let bad = |m: String| Err(ExecutorError::InvalidOutcome(m));
    match (&outcome.failure, outcome.success) {
        (Some(failure), true) => {
            return bad(format!(
                "success is true but failure is set (stage {}, reason {:?})",
                failure.stage, failure.reason
            ));
        }
        (None, false) => return bad("success is false but no failure is given".into()),
        (Some(failure), false) if failure.reason.trim().is_empty() => {
            return bad(format!(
                "failure at stage {} has an empty reason",
                failure.stage
            ));
        }
        _ => {}
    }
    let timings = outcome.timings;
    for (name, value) in [
        ("planning_s", timings.planning_s),
        ("execution_s", timings.execution_s),
    ] {
        if !value.is_finite() || value < 0.0 {
            return bad(format!(
                "timings.{name} is {value}, must be finite and >= 0"
            ));
        }
    }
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

fn invalid(message: String) -> ExecutorError {
    ExecutorError::InvalidRequest(message)
}

fn finite_all(values: &[f64], what: impl Fn() -> String) -> Result<(), ExecutorError> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((i, v)) => Err(invalid(format!("{}[{i}] is {v}", what()))),
        None => Ok(()),
    }
}

fn normalized_point(point: &[f64; 2], what: impl Fn() -> String) -> Result<(), ExecutorError> {
    finite_all(point, &what)?;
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

fn unit_quaternion(q: &[f64; 4], what: impl Fn() -> String) -> Result<(), ExecutorError> {
    finite_all(q, &what)?;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(invalid(format!(
            "{} {q:?} has norm {norm}, not a unit quaternion",
            what()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use pvla_contracts::{
        ExecutionTimings, Failure, FailureStage, GeometryKind, Heatmap, RobotState, Scene,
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
        }
    }

    fn request(targets: Vec<SlotTarget>) -> ExecuteRequest {
        ExecuteRequest {
            targets,
            robot: RobotState::default(),
            scene: Scene::default(),
        }
    }

    fn refusal(request: &ExecuteRequest) -> String {
        match validate_request(request) {
            Err(ExecutorError::InvalidRequest(m)) => m,
            other => panic!("expected InvalidRequest, got {other:?}"),
        }
    }

    #[test]
    fn a_finite_request_passes() {
        validate_request(&request(vec![target("pick"), target("place")])).unwrap();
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
        };
        assert!(refusal(&r).contains("joint `waist` position is NaN"));
    }

    #[test]
    fn contradictory_outcomes_are_refused() {
        let ok = ExecuteOutcome {
            success: true,
            failure: None,
            trajectory: None,
            timings: ExecutionTimings::default(),
        };
        validate_outcome(&ok).unwrap();
        let mut failed_without_reason = ok.clone();
        failed_without_reason.success = false;
        assert!(validate_outcome(&failed_without_reason).is_err());
        let mut succeeded_with_failure = ok.clone();
        succeeded_with_failure.failure = Some(Failure {
            stage: FailureStage::Planning,
            reason: "unreachable".into(),
        });
        assert!(validate_outcome(&succeeded_with_failure).is_err());
        let mut negative_time = ok;
        negative_time.timings.planning_s = -1.0;
        let err = validate_outcome(&negative_time).unwrap_err().to_string();
        assert!(err.contains("timings.planning_s is -1"), "{err}");
    }
}
