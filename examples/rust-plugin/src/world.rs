//! A point-mass world: the tool is a point that end-effector deltas move,
//! and an episode succeeds when it ends within 1 cm of the task's goal.
//! The template for a world plugin; also what the tests drive
//! `PluginWorld` and the world conformance cases with.
//!
//! Config: `{}` (no keys). Tasks: `reach_goal` (goal 5 cm above the table at
//! (0.3, 0.1)). It offers `grasp_hint` (a grasp at the pick point, source
//! `simulator`) but not `collision_boxes`.

use std::collections::BTreeMap;

use pvla_execution::{ExecutionError, FromConfig, World};
use pvla_interface::{
    ApplyReport, CameraModel, Command, CommandKind, DepthImage, EpisodeSpec, Evaluation, Failure,
    FailureStage, GraspPose, GraspSource, GripperAction, Observation, Pose, RgbImage, RobotState,
    WorldDescription,
};

const START: [f64; 3] = [0.25, 0.0, 0.25];
const GOAL: [f64; 3] = [0.30, 0.10, 0.05];
const TOLERANCE_M: f64 = 0.01;
const CONTROL_HZ: f64 = 5.0;
/// Rows of end-effector deltas an episode allows.
const STEP_BUDGET: usize = 400;
/// Top-down tool: 180 degrees about x.
const TOOL_DOWN_XYZW: [f64; 4] = [1.0, 0.0, 0.0, 0.0];
const JOINTS: [&str; 3] = ["x", "y", "z"];

/// The point, its gripper and its clock.
#[derive(Debug, Clone)]
pub struct PointMassWorld {
    position: [f64; 3],
    gripper_open: bool,
    rows: usize,
    time_s: f64,
}

impl FromConfig for PointMassWorld {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        match config.as_object() {
            Some(keys) if keys.is_empty() => Ok(PointMassWorld {
                position: START,
                gripper_open: true,
                rows: 0,
                time_s: 0.0,
            }),
            _ => Err(ExecutionError::InvalidConfig(format!(
                "the point-mass world takes no config keys, got {config}"
            ))),
        }
    }
}

impl PointMassWorld {
    fn camera() -> CameraModel {
        CameraModel {
            width: 8,
            height: 6,
            fx: 6.0,
            fy: 6.0,
            cx: 3.5,
            cy: 2.5,
            robot_from_camera_translation: [0.3, 0.0, 0.6],
            robot_from_camera_rotation_xyzw: TOOL_DOWN_XYZW,
        }
    }

    fn robot(&self) -> RobotState {
        RobotState {
            joint_names: JOINTS.map(String::from).to_vec(),
            positions: self.position.to_vec(),
            end_effector: Some(Pose {
                position: self.position,
                orientation_xyzw: TOOL_DOWN_XYZW,
            }),
        }
    }

    fn distance_to_goal(&self) -> f64 {
        (0..3)
            .map(|i| (self.position[i] - GOAL[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    fn report(&self) -> ApplyReport {
        ApplyReport {
            robot: self.robot(),
            time_s: self.time_s,
            episode_over: self.rows >= STEP_BUDGET,
        }
    }
}

impl World for PointMassWorld {
    fn describe(&self) -> WorldDescription {
        WorldDescription {
            name: "point-mass".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            tasks: vec!["reach_goal".into()],
            suites: Default::default(),
            commands: vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper],
            robot: "point-mass".into(),
            joint_names: JOINTS.map(String::from).to_vec(),
            control_hz: CONTROL_HZ,
            camera: Self::camera(),
            capabilities: vec!["grasp_hint".into()],
        }
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        if episode.task != "reach_goal" {
            return Err(ExecutionError::InvalidRequest(format!(
                "unknown task `{}` (tasks: reach_goal)",
                episode.task
            )));
        }
        self.position = START;
        self.gripper_open = true;
        self.rows = 0;
        self.time_s = 0.0;
        self.observe()
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        let camera = Self::camera();
        let pixels = (camera.width * camera.height) as usize;
        Ok(Observation {
            rgb: RgbImage {
                width: camera.width,
                height: camera.height,
                data: vec![if self.gripper_open { 200 } else { 50 }; pixels * 3],
            },
            depth: Some(DepthImage {
                width: camera.width,
                height: camera.height,
                data: vec![0.6; pixels],
            }),
            camera,
            robot: self.robot(),
            instruction: "move the point to the goal".into(),
            fields: BTreeMap::from([("goal".to_string(), "goal".to_string())]),
        })
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        command
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
        if self.rows >= STEP_BUDGET {
            return Err(ExecutionError::InvalidRequest(format!(
                "the episode is over ({STEP_BUDGET} control steps)"
            )));
        }
        match command {
            Command::EndEffectorDeltas(deltas) => {
                for row in &deltas.actions {
                    for (p, d) in self.position.iter_mut().zip(row) {
                        *p += d;
                    }
                    self.gripper_open = row[6] > 0.5;
                    self.rows += 1;
                    self.time_s += 1.0 / deltas.rate_hz;
                }
            }
            Command::Gripper(g) => {
                self.gripper_open = g.action == GripperAction::Open;
                self.time_s += 0.5;
            }
            other => {
                return Err(ExecutionError::InvalidRequest(format!(
                    "the point-mass world does not accept `{}` commands",
                    other.kind()
                )));
            }
        }
        Ok(self.report())
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        let distance = self.distance_to_goal();
        let success = distance <= TOLERANCE_M;
        Ok(Evaluation {
            success,
            failure: (!success).then(|| Failure {
                stage: FailureStage::Other,
                reason: format!("ended {distance:.4} m from the goal (tolerance {TOLERANCE_M} m)"),
            }),
            facts: BTreeMap::from([("at_goal".to_string(), success)]),
            time_s: self.time_s,
        })
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        Ok(GraspPose {
            position: pick,
            closing_axis: [0.0, 1.0, 0.0],
            yaw: 0.0,
            object_width_m: 0.03,
            opening_m: 0.05,
            support_z: 0.0,
            surface_z: pick[2] + 0.015,
            source: GraspSource::Simulator,
            object_centre: None,
        })
    }
}
