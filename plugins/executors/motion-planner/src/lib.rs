//! The built-in planner executor (`motion-planner`): a PICK grasp and a
//! PLACE point become collision-aware joint trajectories for a WidowX 250s,
//! planned with `pvla-motion`.
//!
//! It sees what a robot has: the slot targets (the PICK slot with the
//! [`GraspPose`] the runner computed from perception), the robot's joint
//! state, and a collision world whose source is named. Segments, one per
//! `execute` call so that each is planned from the state the world reports:
//! approach above the grasp, descend, close, lift, transfer above the place,
//! lower, release, retreat. Free-space moves use
//! `Planner::plan_to_pose`, straight vertical ones `plan_cartesian`. The
//! obstacle being grasped is left out of the segments that must touch it,
//! and the goal out of those that lower onto it: an obstacle is "the
//! source" when the pinch point lies within [`SOURCE_MARGIN`] of its
//! footprint, "the goal" when the place point lies within [`GOAL_MARGIN`]
//! of it; no obstacle is recognised by name. A collision world built from
//! depth also holds the robot itself (the camera sees the arm): obstacles
//! the robot's collision model already penetrates at its starting joints
//! are the robot and are dropped (a self filter, as depth-based planning
//! stacks do with the robot model).
//!
//! The executor is written once against the [`planner::Planner`] protocol:
//! `motion-planner` plans with `pvla-motion` in process
//! ([`planner::InProcessPlanner`]); `curobo-planner` (feature `remote`)
//! sends the same calls to the cuRobo sidecar of `plugins/executors/curobo-bridge`
//! over Zenoh ([`remote::RemotePlanner`]). A planner that does not answer
//! ends the episode as a planning failure naming it; the next episode asks
//! again, so a restarted sidecar is used as soon as it is back.

mod error;
pub mod planner;
#[cfg(feature = "remote")]
pub mod remote;

use glam::{DQuat, DVec3};
use pvla_execution::{BuiltinExecutor, ExecutionError, Executor, FromConfig};
use pvla_interface::{
    Command, CommandKind, ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutionTimings,
    ExecutorDescription, ExecutorKind, Failure, FailureStage, GripperCommand, RobotState, SceneBox,
    SegmentPlan,
};
use pvla_motion::RobotModel;
use pvla_pick_place::{PickPlaceTargets, Segment};

pub use error::PlannerError;
use planner::{
    GoalOrientation, InProcessPlanner, JointState, PathKind, PlanPoseRequest, Planner,
    SetWorldRequest, ToolGoal, default_speeds,
};

/// Executor name in the built-in registry.
pub const NAME: &str = "motion-planner";
/// An obstacle whose footprint is this close (m, in xy) to the pinch point
/// is the object being grasped.
pub const SOURCE_MARGIN: f64 = 0.03;
/// An obstacle whose footprint is this close (m, in xy) to the place point
/// is the goal.
pub const GOAL_MARGIN: f64 = 0.02;

/// Settings from the pipeline's `[executor] config` table (the keys every
/// planner executor shares).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerConfig {
    /// Height of the approach and transfer poses above the grasp / release.
    pub approach_height_m: f64,
    /// Lift after closing.
    pub lift_height_m: f64,
    /// Fraction of the joint velocity limits used while carrying: a friction
    /// grasp slips under the accelerations of a full-speed move.
    pub carry_velocity_scale: f64,
    /// Cartesian speed while carrying, m/s.
    pub carry_cartesian_speed: f64,
}

impl Default for PlannerConfig {
    fn default() -> PlannerConfig {
        PlannerConfig {
            approach_height_m: 0.08,
            lift_height_m: 0.10,
            carry_velocity_scale: 0.25,
            carry_cartesian_speed: 0.06,
        }
    }
}

impl PlannerConfig {
    /// The keys [`PlannerConfig::from_json`] reads.
    pub const KEYS: [&str; 4] = [
        "approach_height_m",
        "lift_height_m",
        "carry_velocity_scale",
        "carry_cartesian_speed",
    ];

    /// Parse the config table; every key optional, unknown keys refused.
    pub fn from_json(config: &serde_json::Value) -> Result<PlannerConfig, ExecutionError> {
        PlannerConfig::from_json_for(NAME, config, &[])
    }

    /// Parse the config table of executor `name`, which reads `extra` keys
    /// of its own (skipped here); others are refused.
    pub fn from_json_for(
        name: &str,
        config: &serde_json::Value,
        extra: &[&str],
    ) -> Result<PlannerConfig, ExecutionError> {
        let mut out = PlannerConfig::default();
        let table = match config {
            serde_json::Value::Null => return Ok(out),
            serde_json::Value::Object(t) => t,
            other => {
                return Err(ExecutionError::InvalidConfig(format!(
                    "{name} config must be a table, got {other}"
                )));
            }
        };
        for (key, value) in table {
            let slot = match key.as_str() {
                "approach_height_m" => &mut out.approach_height_m,
                "lift_height_m" => &mut out.lift_height_m,
                "carry_velocity_scale" => &mut out.carry_velocity_scale,
                "carry_cartesian_speed" => &mut out.carry_cartesian_speed,
                k if extra.contains(&k) => continue,
                _ => {
                    return Err(ExecutionError::InvalidConfig(format!(
                        "unknown key `{key}` in {name} config (known: {})",
                        PlannerConfig::KEYS
                            .iter()
                            .chain(extra)
                            .copied()
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
            };
            *slot = value
                .as_f64()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    ExecutionError::InvalidConfig(format!(
                        "{name} config `{key}` must be a positive number, got {value}"
                    ))
                })?;
        }
        if out.carry_velocity_scale > 1.0 {
            return Err(ExecutionError::InvalidConfig(format!(
                "{name} config `carry_velocity_scale` must be at most 1, got {}",
                out.carry_velocity_scale
            )));
        }
        Ok(out)
    }
}

/// The segments this planner runs: from the approach (the arm starts with
/// its jaws open).
const ORDER: &[Segment] = Segment::ALL.split_at(1).1;

/// Where one pick-and-place goes, fixed at its first step from the slot
/// targets, the PICK grasp and the collision world. Public so that other
/// executors planning some of these segments (the `openpi` executor's
/// `handoff` guidance) place them exactly as this executor does.
#[derive(Debug, Clone)]
pub struct PickPlace {
    /// Grasp and release places, as every pick-and-place executor reads them.
    pub targets: PickPlaceTargets,
    /// The collision world less the robot itself.
    pub obstacles: Vec<SceneBox>,
    /// Indices into `obstacles` of the grasped object and of the goal.
    pub source: Vec<usize>,
    pub goal: Vec<usize>,
}

/// One episode: where it goes and how far it got.
#[derive(Debug, Clone)]
struct Episode {
    at: PickPlace,
    next: usize,
    /// What the planner said for each planned segment.
    planned: Vec<SegmentPlan>,
}

/// The status a segment records when the planner did not answer.
pub const UNREACHABLE_STATUS: &str = "planner unreachable";

/// The planner executor, on any [`Planner`].
pub struct MotionPlanner {
    name: String,
    config: PlannerConfig,
    /// The robot the executor reads joints of and filters out of the
    /// collision world; the planner must plan the same joints.
    model: RobotModel,
    planner: Box<dyn Planner>,
    /// Whether the planner has said it plans `model`'s joints.
    planner_checked: bool,
    episode: Option<Episode>,
}

impl MotionPlanner {
    /// The built-in `motion-planner`: pvla-motion in this process.
    pub fn new(config: PlannerConfig) -> Result<MotionPlanner, ExecutionError> {
        let model = RobotModel::wx250s();
        let planner = Box::new(InProcessPlanner::new(model.clone()));
        MotionPlanner::with_planner(NAME, config, model, planner)
    }

    /// Executor `name` planning with `planner`, which must plan `model`'s
    /// joints under its names (asked at the first episode).
    pub fn with_planner(
        name: &str,
        config: PlannerConfig,
        model: RobotModel,
        planner: Box<dyn Planner>,
    ) -> Result<MotionPlanner, ExecutionError> {
        Ok(MotionPlanner {
            name: name.to_string(),
            config,
            model,
            planner,
            planner_checked: false,
            episode: None,
        })
    }

    /// Asks the planner what it plans, once: a planner of other joints is a
    /// config error; one that does not answer fails this episode.
    fn check_planner(&mut self) -> Result<Option<Failure>, ExecutionError> {
        if self.planner_checked {
            return Ok(None);
        }
        let d = match self.planner.describe() {
            Ok(d) => d,
            Err(e @ PlannerError::Unreachable { .. }) => {
                return Ok(Some(Failure {
                    stage: FailureStage::Planning,
                    reason: format!("describe: {e}"),
                }));
            }
            Err(e) => {
                return Err(ExecutionError::Internal {
                    executor: self.name.clone(),
                    message: e.to_string(),
                });
            }
        };
        if d.joint_names != self.model.joint_names() {
            return Err(ExecutionError::InvalidConfig(format!(
                "{}: planner `{}` plans joints {:?} of robot `{}`, this executor drives {:?} of `{}`",
                self.name,
                d.planner,
                d.joint_names,
                d.robot,
                self.model.joint_names(),
                self.model.name
            )));
        }
        self.planner_checked = true;
        Ok(None)
    }

    /// What the planner said for every segment planned so far this episode.
    pub fn segment_plans(&self) -> &[SegmentPlan] {
        self.episode.as_ref().map_or(&[], |e| &e.planned)
    }

    /// The command of the next segment, planned from `robot`.
    fn next_command(
        &mut self,
        robot: &RobotState,
    ) -> Result<(Segment, Result<Command, Failure>), ExecutionError> {
        let joints = arm_joints(&self.name, &self.model, robot)?;
        let episode = self.episode.as_mut().ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{}: no episode started (send step 0 first)",
                self.name
            ))
        })?;
        let segment = *ORDER.get(episode.next).ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{}: the episode's pick-and-place is done; reset for the next one",
                self.name
            ))
        })?;
        episode.next += 1;
        let Some(motion) = episode.at.motion(segment, &self.config) else {
            return Ok((
                segment,
                Ok(Command::Gripper(GripperCommand {
                    action: segment.gripper().expect("a gripper segment"),
                    force_limit_n: None,
                    opening_m: None,
                })),
            ));
        };
        let (velocity_scale, cartesian_speed) = if segment.carrying() {
            (
                self.config.carry_velocity_scale,
                self.config.carry_cartesian_speed,
            )
        } else {
            default_speeds()
        };
        let request = PlanPoseRequest {
            start: JointState {
                joint_names: self.model.joint_names(),
                positions: joints,
            },
            goal: motion.goal,
            path: motion.path,
            velocity_scale,
            cartesian_speed,
        };
        let boxes = episode.at.obstacles_without(&motion.excluded);
        let planned = self
            .planner
            .set_world(&SetWorldRequest { cuboids: boxes })
            .and_then(|()| self.planner.plan_pose(&request));
        let command = segment_command(&self.name, segment, planned, &mut episode.planned)?;
        Ok((segment, command))
    }
}

/// A segment's planner answer as the episode's next command, or the
/// failure that ends it; what the planner said is appended to `log`. A
/// planner that did not answer fails the segment; a request it refused is
/// this executor's error.
fn segment_command(
    name: &str,
    segment: Segment,
    planned: Result<planner::PlanResult, PlannerError>,
    log: &mut Vec<SegmentPlan>,
) -> Result<Result<Command, Failure>, ExecutionError> {
    let plan = match planned {
        Ok(plan) => plan,
        Err(e @ PlannerError::Unreachable { .. }) => {
            log.push(SegmentPlan {
                segment: segment.name().to_string(),
                status: UNREACHABLE_STATUS.to_string(),
                solve_time_s: 0.0,
            });
            return Ok(Err(Failure {
                stage: FailureStage::Planning,
                reason: format!("{}: {e}", segment.name()),
            }));
        }
        Err(e @ PlannerError::InvalidRequest { .. }) => {
            return Err(ExecutionError::InvalidRequest(format!(
                "{name}: planning `{}`: {e}",
                segment.name()
            )));
        }
        Err(e) => {
            return Err(ExecutionError::Internal {
                executor: name.to_string(),
                message: format!("planning `{}`: {e}", segment.name()),
            });
        }
    };
    log.push(SegmentPlan {
        segment: segment.name().to_string(),
        status: plan.status.clone(),
        solve_time_s: plan.solve_time_s,
    });
    Ok(match plan.trajectory {
        Some(trajectory) if plan.status == planner::status::SUCCESS => {
            Ok(Command::JointTrajectory(trajectory))
        }
        _ => Err(Failure {
            stage: FailureStage::Planning,
            reason: format!("{}: {}", segment.name(), plan.status),
        }),
    })
}

/// Where a tool segment takes the tool, along which kind of path, and the
/// obstacle boxes it may touch (the held source, the goal it lowers onto).
struct SegmentMotion {
    goal: ToolGoal,
    path: PathKind,
    excluded: Vec<usize>,
}

impl PickPlace {
    /// The motion of tool segment `segment` at `config`'s heights; `None`
    /// for a gripper segment.
    fn motion(&self, segment: Segment, config: &PlannerConfig) -> Option<SegmentMotion> {
        let t = &self.targets;
        let goal = |xy: DVec3, z: f64| ToolGoal {
            position: [xy.x, xy.y, z],
            orientation: GoalOrientation::TopDown { yaw: Some(t.yaw) },
        };
        let with_goal = || {
            let mut excluded = self.source.clone();
            excluded.extend(&self.goal);
            excluded
        };
        let (goal, path, excluded) = match segment {
            // Not in `ORDER` (the jaws start open), but a gripper segment all the same.
            Segment::Open | Segment::Close | Segment::Release => return None,
            Segment::Approach => (
                goal(t.pinch, t.grasp_z + config.approach_height_m),
                PathKind::FreeSpace,
                Vec::new(),
            ),
            Segment::Descend => (
                goal(t.pinch, t.grasp_z),
                PathKind::StraightLine,
                self.source.clone(),
            ),
            Segment::Lift => (
                goal(t.pinch, t.grasp_z + config.lift_height_m),
                PathKind::StraightLine,
                self.source.clone(),
            ),
            Segment::Transfer => (
                goal(t.place, t.release_z + config.approach_height_m),
                PathKind::FreeSpace,
                self.source.clone(),
            ),
            Segment::Lower => (
                goal(t.place, t.release_z),
                PathKind::StraightLine,
                with_goal(),
            ),
            Segment::Retreat => (
                goal(t.place, t.release_z + config.approach_height_m),
                PathKind::StraightLine,
                with_goal(),
            ),
        };
        Some(SegmentMotion {
            goal,
            path,
            excluded,
        })
    }

    /// Reads the PICK target with its grasp, the PLACE target and the
    /// collision world of step 0 of `request`; `executor` names the caller
    /// in errors, `model` is the robot whose joints the request reports.
    pub fn from_request(
        executor: &str,
        model: &RobotModel,
        request: &ExecuteRequest,
    ) -> Result<PickPlace, ExecutionError> {
        let t = PickPlaceTargets::from_request(executor, request)?;
        let start = arm_joints(executor, model, &request.robot)?;
        let obstacles = without_robot(executor, model, &start, &request.collision.obstacles)?;
        let near = |p: DVec3, margin: f64| -> Vec<usize> {
            obstacles
                .iter()
                .enumerate()
                .filter(|(_, b)| footprint_distance(b, p) <= margin)
                .map(|(i, _)| i)
                .collect()
        };
        let source = near(t.pinch, SOURCE_MARGIN);
        let goal = near(t.place, GOAL_MARGIN);
        Ok(PickPlace {
            targets: t,
            source,
            goal,
            obstacles,
        })
    }

    /// The obstacles less those at `excluded` (indices into `obstacles`).
    pub fn obstacles_without(&self, excluded: &[usize]) -> Vec<SceneBox> {
        self.obstacles
            .iter()
            .enumerate()
            .filter(|(i, _)| !excluded.contains(i))
            .map(|(_, b)| b.clone())
            .collect()
    }
}

/// `obstacles` less those the robot penetrates at `q` (it is seeing itself).
fn without_robot(
    executor: &str,
    model: &RobotModel,
    q: &[f64],
    obstacles: &[SceneBox],
) -> Result<Vec<SceneBox>, ExecutionError> {
    let mut kept = Vec::with_capacity(obstacles.len());
    for b in obstacles {
        let oriented = pvla_motion::OrientedBox::try_from(b).map_err(|e| {
            ExecutionError::InvalidRequest(format!("{}: collision world: {e}", executor))
        })?;
        let distance = model
            .min_obstacle_distance(q, std::slice::from_ref(&oriented))
            .map_err(|e| ExecutionError::Internal {
                executor: executor.to_string(),
                message: e.to_string(),
            })?;
        if distance >= 0.0 {
            kept.push(b.clone());
        }
    }
    Ok(kept)
}

/// The arm's joints of `robot`, in the model's order, found by name.
pub fn arm_joints(
    executor: &str,
    model: &RobotModel,
    robot: &RobotState,
) -> Result<Vec<f64>, ExecutionError> {
    if robot.joint_names.len() != robot.positions.len() {
        return Err(ExecutionError::InvalidRequest(format!(
            "{executor}: robot state has {} joint names and {} positions",
            robot.joint_names.len(),
            robot.positions.len()
        )));
    }
    model
        .joint_names()
        .iter()
        .map(|name| {
            let i = robot
                .joint_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| {
                    ExecutionError::InvalidRequest(format!(
                        "{executor}: robot state has no joint `{name}` (it has {:?}); this planner drives a wx250s",
                        robot.joint_names
                    ))
                })?;
            let v = robot.positions[i];
            if v.is_finite() {
                Ok(v)
            } else {
                Err(ExecutionError::InvalidRequest(format!(
                    "{executor}: joint `{name}` position {v} is not finite"
                )))
            }
        })
        .collect()
}

/// Distance in xy from `p` to the footprint of box `b` (0 inside).
fn footprint_distance(b: &SceneBox, p: DVec3) -> f64 {
    let q = DQuat::from_array(b.orientation_xyzw).normalize();
    let local = q.inverse() * (p - DVec3::from_array(b.center));
    let dx = (local.x.abs() - b.half_extents[0]).max(0.0);
    let dy = (local.y.abs() - b.half_extents[1]).max(0.0);
    (dx * dx + dy * dy).sqrt()
}

impl Executor for MotionPlanner {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: self.name.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Planner,
            slots: vec![
                ConsumedSlot::point("pick", true),
                ConsumedSlot::point("place", false),
            ],
            commands: vec![CommandKind::JointTrajectory, CommandKind::Gripper],
            observe_every_step: false,
            capabilities: vec!["collision_aware".into()],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        self.episode = None;
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        if request.step == 0 {
            self.episode = Some(Episode {
                at: PickPlace::from_request(&self.name, &self.model, request)?,
                next: 0,
                planned: Vec::new(),
            });
            if let Some(failure) = self.check_planner()? {
                return Ok(ExecuteStep::give_up(failure));
            }
        }
        let before = self.segment_plans().len();
        let (segment, command) = self.next_command(&request.robot)?;
        // What the planner said in this call: its status and solve time,
        // for the run's table.
        let plans = self.segment_plans()[before..].to_vec();
        let timings = ExecutionTimings::planning(plans.iter().map(|p| p.solve_time_s).sum());
        let step = match command {
            Ok(command) if segment == Segment::Retreat => ExecuteStep::finish(vec![command]),
            command => ExecuteStep::next(command),
        };
        Ok(step.timed(timings).planned(plans))
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutionError> {
    Ok(Box::new(MotionPlanner::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });

impl FromConfig for MotionPlanner {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        MotionPlanner::new(PlannerConfig::from_json(config)?)
    }
}

// The cdylib is a C ABI executor plugin; behind `plugin` so that binaries
// linking the rlib carry no exported symbols.
#[cfg(feature = "plugin")]
pvla_plugin_sdk::export_executor!(MotionPlanner);
