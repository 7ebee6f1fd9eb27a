//! The planner protocol: what the planner executor asks of a motion planner,
//! whichever planner answers.
//!
//! Three calls, after cuRobo's (`update_world`, `plan_pose`, `plan_cspace`):
//!
//! | call | request | reply |
//! |---|---|---|
//! | `describe` | nothing | [`PlannerDescription`] |
//! | `set_world` | [`SetWorldRequest`]: cuboids in the robot frame | the number of cuboids |
//! | `plan_pose` | [`PlanPoseRequest`]: start joints, tool goal, free space or straight line | [`PlanResult`] |
//! | `plan_joint` | [`PlanJointRequest`]: start and goal joints | [`PlanResult`] |
//!
//! A [`PlanResult`] carries a status from cuRobo's vocabulary ([`status`]),
//! the interpolated trajectory and its `dt` on success, and the solve time.
//! A plan before any `set_world` is an `"Invalid Query"`: the planner never
//! guesses the world. Malformed input (a joint the robot does not have, a
//! NaN) is not a status but a [`PlannerError::InvalidRequest`].
//!
//! [`InProcessPlanner`] answers with `pvla-motion` in this process;
//! `crate::remote::RemotePlanner` (feature `remote`) sends the same calls to
//! a planner served over Zenoh, the cuRobo sidecar of
//! `plugins/executors/curobo-bridge`, whose README spells out the wire form.

use glam::{DQuat, DVec3};
use pvla_interface::{JointTrajectory, SceneBox};
use pvla_motion::{IkTarget, OrientedBox, PlanOptions, Pose, RobotModel};
use serde::{Deserialize, Serialize};

use crate::PlannerError;

/// Version of the planner protocol (the wire form in
/// `plugins/executors/curobo-bridge/README.md`); bumped on any change an older peer
/// could misread.
pub const PLANNER_PROTOCOL_VERSION: u32 = 1;

/// cuRobo's status strings (`MotionGenStatus` in v0.7, the same words in
/// v0.8's results). A planner may send others; they are kept verbatim and
/// count as failures.
pub mod status {
    pub const SUCCESS: &str = "Success";
    pub const IK_FAIL: &str = "IK Fail";
    pub const GRAPH_FAIL: &str = "Graph Fail";
    pub const TRAJOPT_FAIL: &str = "TrajOpt Fail";
    pub const FINETUNE_TRAJOPT_FAIL: &str = "Finetune TrajOpt Fail";
    pub const INVALID_QUERY: &str = "Invalid Query";
    pub const START_COLLIDING: &str = "Start state is colliding with world";
    pub const START_SELF_COLLISION: &str = "Start state is in self-collision";
    pub const START_OUT_OF_LIMITS: &str = "Start state is out of joint limits";
}

/// Joint positions with their names (cuRobo's `JointState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointState {
    pub joint_names: Vec<String>,
    pub positions: Vec<f64>,
}

/// What the tool's orientation must be at the goal.
///
/// The WidowX 250s has 6 joints, so it cannot reach every orientation at
/// every point of its workspace; the pick-and-place asks for top-down goals
/// (tool x-axis straight down), with the yaw of the grasp or, `yaw: None`,
/// any yaw. A planner that needs a full pose (cuRobo's `GoalToolPose`)
/// gets `Rz(yaw) Ry(pi/2)`; for a free yaw the cuRobo sidecar takes the
/// yaw of the start pose, as pvla-motion's straight lines do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GoalOrientation {
    TopDown {
        yaw: Option<f64>,
    },
    /// A full orientation, unit quaternion xyzw (robot frame).
    Exact {
        xyzw: [f64; 4],
    },
}

/// A tool-frame goal in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolGoal {
    /// Metres.
    pub position: [f64; 3],
    pub orientation: GoalOrientation,
}

/// How the tool gets to a pose goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathKind {
    /// Any collision-free path.
    FreeSpace,
    /// The tool on a straight line (descend onto an object, lift it).
    StraightLine,
}

/// `set_world`: the obstacles, replacing the previous world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetWorldRequest {
    /// Cuboids in the robot frame (centre, half extents, xyzw orientation).
    pub cuboids: Vec<SceneBox>,
}

/// `plan_pose`: from `start` to a tool goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanPoseRequest {
    pub start: JointState,
    pub goal: ToolGoal,
    pub path: PathKind,
    /// Fraction of each joint's velocity limit the motion may use, (0, 1].
    pub velocity_scale: f64,
    /// Tool speed on a straight line, m/s.
    pub cartesian_speed: f64,
}

/// `plan_joint`: from `start` to a goal configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanJointRequest {
    pub start: JointState,
    pub goal: JointState,
    /// Fraction of each joint's velocity limit the motion may use, (0, 1].
    pub velocity_scale: f64,
}

/// A planner's answer to `plan_pose` or `plan_joint`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanResult {
    /// cuRobo's vocabulary ([`status`]), passed through as the planner said it.
    pub status: String,
    /// The interpolated trajectory, start and goal included; present exactly
    /// when `status` is `"Success"`.
    pub trajectory: Option<JointTrajectory>,
    /// Wall-clock seconds the planner spent on this call.
    pub solve_time_s: f64,
}

impl PlanResult {
    pub fn success(&self) -> bool {
        self.status == status::SUCCESS
    }
}

/// A planner's answer to `describe`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerDescription {
    /// What plans, with its version: `pvla-motion 0.1.0`, `curobo 0.8.0`,
    /// `planner double (numpy)`.
    pub planner: String,
    /// The robot's name (`wx250s`).
    pub robot: String,
    /// The planned joints, in the order every joint vector uses.
    pub joint_names: Vec<String>,
    /// The frame pose goals are for (`ee_gripper_link`).
    pub tool_frame: String,
}

/// A motion planner answering the planner protocol.
pub trait Planner: Send {
    /// What plans, for which robot and joints (a remote planner is asked
    /// once, on first use).
    fn describe(&mut self) -> Result<PlannerDescription, PlannerError>;
    /// Replaces the world.
    fn set_world(&mut self, request: &SetWorldRequest) -> Result<(), PlannerError>;
    fn plan_pose(&mut self, request: &PlanPoseRequest) -> Result<PlanResult, PlannerError>;
    fn plan_joint(&mut self, request: &PlanJointRequest) -> Result<PlanResult, PlannerError>;
}

/// Checks a plan result against the planner's joints: success exactly with a
/// trajectory, the trajectory over those joints with a positive `dt` and
/// finite rows of the right length, a finite solve time. What a remote
/// planner sends is held to this before the executor acts on it.
pub fn check_result(
    result: &PlanResult,
    joint_names: &[String],
    planner: &str,
) -> Result<(), PlannerError> {
    let bad = |message: String| PlannerError::InvalidReply {
        planner: planner.to_string(),
        message,
    };
    if !(result.solve_time_s.is_finite() && result.solve_time_s >= 0.0) {
        return Err(bad(format!(
            "solve_time_s {} is not a finite non-negative number",
            result.solve_time_s
        )));
    }
    match (&result.trajectory, result.success()) {
        (None, false) => Ok(()),
        (Some(_), false) => Err(bad(format!(
            "status `{}` comes with a trajectory; only \"Success\" does",
            result.status
        ))),
        (None, true) => Err(bad("status \"Success\" comes without a trajectory".into())),
        (Some(t), true) => {
            if t.joint_names != joint_names {
                return Err(bad(format!(
                    "the trajectory is over joints {:?}, the robot's are {joint_names:?}",
                    t.joint_names
                )));
            }
            if !(t.dt.is_finite() && t.dt > 0.0) {
                return Err(bad(format!("trajectory dt {} is not positive", t.dt)));
            }
            if t.positions.is_empty() {
                return Err(bad("the trajectory has no rows".into()));
            }
            for (i, row) in t.positions.iter().enumerate() {
                if row.len() != joint_names.len() || row.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!(
                        "trajectory row {i} {row:?} is not {} finite values",
                        joint_names.len()
                    )));
                }
            }
            Ok(())
        }
    }
}

/// The `pvla-motion` planner (SQP with clarabel) in this process.
pub struct InProcessPlanner {
    model: RobotModel,
    description: PlannerDescription,
    /// `None` until the first `set_world`.
    world: Option<Vec<OrientedBox>>,
    /// One planner per speed asked for, made on first use.
    planners: Vec<((f64, f64), pvla_motion::Planner)>,
}

/// The speed settings of a default `pvla-motion` planner: what the
/// executor's free moves ask for, so that they plan exactly as before.
pub fn default_speeds() -> (f64, f64) {
    let o = PlanOptions::default();
    (o.velocity_scale, o.cartesian_speed)
}

impl InProcessPlanner {
    pub fn new(model: RobotModel) -> InProcessPlanner {
        let description = PlannerDescription {
            planner: format!("pvla-motion {}", env!("CARGO_PKG_VERSION")),
            robot: model.name.clone(),
            joint_names: model.joint_names(),
            tool_frame: model.end_effector_name.clone(),
        };
        InProcessPlanner {
            model,
            description,
            world: None,
            planners: Vec::new(),
        }
    }

    fn invalid(&self, message: String) -> PlannerError {
        PlannerError::InvalidRequest {
            planner: self.description.planner.clone(),
            message,
        }
    }

    /// The start's positions, in the model's joint order (names must match).
    fn joints(&self, state: &JointState, what: &str) -> Result<Vec<f64>, PlannerError> {
        if state.joint_names != self.description.joint_names {
            return Err(self.invalid(format!(
                "{what} is over joints {:?}, the robot `{}` has {:?}",
                state.joint_names, self.model.name, self.description.joint_names
            )));
        }
        if state.positions.len() != state.joint_names.len() {
            return Err(self.invalid(format!(
                "{what} has {} names and {} positions",
                state.joint_names.len(),
                state.positions.len()
            )));
        }
        Ok(state.positions.clone())
    }

    /// The planner for these speeds, with the current world.
    fn planner(
        &mut self,
        velocity_scale: f64,
        cartesian_speed: f64,
    ) -> Result<Option<&pvla_motion::Planner>, PlannerError> {
        let Some(world) = &self.world else {
            return Ok(None);
        };
        let key = (velocity_scale, cartesian_speed);
        let index = match self.planners.iter().position(|(k, _)| *k == key) {
            Some(i) => i,
            None => {
                let options = PlanOptions {
                    velocity_scale,
                    cartesian_speed,
                    ..PlanOptions::default()
                };
                let planner = pvla_motion::Planner::new(self.model.clone(), options)
                    .map_err(|e| self.invalid(e.to_string()))?;
                self.planners.push((key, planner));
                self.planners.len() - 1
            }
        };
        let planner = &mut self.planners[index].1;
        planner.set_obstacles(world.clone());
        Ok(Some(planner))
    }

    fn answer(
        &self,
        plan: Result<pvla_motion::MotionPlan, pvla_motion::MotionError>,
    ) -> Result<PlanResult, PlannerError> {
        let plan = plan.map_err(|e| self.invalid(e.to_string()))?;
        Ok(PlanResult {
            status: plan.status.as_str().to_string(),
            trajectory: plan.success().then(|| plan.to_joint_trajectory()),
            solve_time_s: plan.solve_time,
        })
    }
}

/// An "Invalid Query" answer: a plan asked for before any world was set.
fn no_world() -> PlanResult {
    PlanResult {
        status: status::INVALID_QUERY.to_string(),
        trajectory: None,
        solve_time_s: 0.0,
    }
}

impl Planner for InProcessPlanner {
    fn describe(&mut self) -> Result<PlannerDescription, PlannerError> {
        Ok(self.description.clone())
    }

    fn set_world(&mut self, request: &SetWorldRequest) -> Result<(), PlannerError> {
        let boxes = request
            .cuboids
            .iter()
            .map(OrientedBox::try_from)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.invalid(format!("set_world: {e}")))?;
        self.world = Some(boxes);
        Ok(())
    }

    fn plan_pose(&mut self, request: &PlanPoseRequest) -> Result<PlanResult, PlannerError> {
        let start = self.joints(&request.start, "plan_pose start")?;
        let target = ik_target(&request.goal).map_err(|m| self.invalid(m))?;
        let Some(planner) = self.planner(request.velocity_scale, request.cartesian_speed)? else {
            return Ok(no_world());
        };
        let plan = match request.path {
            PathKind::FreeSpace => planner.plan_to_pose(&start, &target),
            PathKind::StraightLine => planner.plan_cartesian(&start, &target),
        };
        self.answer(plan)
    }

    fn plan_joint(&mut self, request: &PlanJointRequest) -> Result<PlanResult, PlannerError> {
        let start = self.joints(&request.start, "plan_joint start")?;
        let goal = self.joints(&request.goal, "plan_joint goal")?;
        let cartesian_speed = default_speeds().1;
        let Some(planner) = self.planner(request.velocity_scale, cartesian_speed)? else {
            return Ok(no_world());
        };
        let plan = planner.plan_to_configuration(&start, &goal);
        self.answer(plan)
    }
}

/// The pvla-motion IK target of a protocol goal.
fn ik_target(goal: &ToolGoal) -> Result<IkTarget, String> {
    let position = DVec3::from_array(goal.position);
    if !position.is_finite() {
        return Err(format!("goal position {:?} is not finite", goal.position));
    }
    Ok(match goal.orientation {
        GoalOrientation::TopDown { yaw: None } => IkTarget::top_down(position),
        GoalOrientation::TopDown { yaw: Some(yaw) } if yaw.is_finite() => {
            IkTarget::top_down_yaw(position, yaw)
        }
        GoalOrientation::TopDown { yaw: Some(yaw) } => {
            return Err(format!("goal yaw {yaw} is not finite"));
        }
        GoalOrientation::Exact { xyzw } => {
            let q = DQuat::from_array(xyzw);
            if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
                return Err(format!(
                    "goal orientation {xyzw:?} is not a unit quaternion (xyzw)"
                ));
            }
            IkTarget::pose(Pose::new(position, q))
        }
    })
}
