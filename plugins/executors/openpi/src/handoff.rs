//! `guidance = "handoff"`: the planner brings the gripper to the typed
//! targets, the policy does the contact between.
//!
//! One episode, one segment per `execute` call, each from the state the
//! world reports:
//!
//! | # | segment | who | what |
//! | --- | --- | --- | --- |
//! | 1 | `approach` | planner, free space | tool top-down (the grasp's yaw) `approach_height_m` above the OFG grasp cue (the PICK slot's perceived grasp), gripper open |
//! | 2 | `grasp` | policy, PICK prompt | descend, close, lift: until the policy has closed the gripper and the tool is `lift_m` above the lowest point it reached in this segment |
//! | 3 | `transfer` | planner, free space, carrying speeds | tool top-down `approach_height_m` above the release height over the Pointing placement target, the held object's box left out of the world |
//! | 4 | `place` | policy, PLACE prompt | lower, release: until the policy has opened the gripper |
//! | 5 | `retreat` | planner, straight line | the gripper open (the world waits for the fingers), then the tool `approach_height_m` straight up, keeping its orientation |
//!
//! The positions come from `pvla_motion_planner::PickPlace`, so the planned
//! segments go exactly where the `motion-planner` executor's would; the
//! planning goes through the planner protocol
//! (`pvla_motion_planner::planner`, here `pvla-motion` in process). "Closed"
//! and "opened" are what the policy commanded in the rows that were
//! executed (the world binarizes the gripper at 0.5), not a sensed grasp: a
//! policy that closes on nothing and lifts is handed over all the same and
//! the world's judgement records the miss. A segment of the policy that
//! does not finish within `policy_calls` calls ends the episode with a
//! recorded failure (stage `grasp` or `place`) naming it.
//!
//! What the paper leaves unsaid (it reports pi0.5 on an AgileX PiPER with
//! "typed spatial guidance inserted before execution", nothing more): how
//! the grasp cue and placement target reach pi0.5 (as images, as motion, as
//! state), where control passes between planner and policy and on what
//! signal, the prompts of each stage, and whether the policy or a planner
//! moves between grasp and tray. The split above (planner in free space,
//! policy at contact, handovers on the policy's own gripper commands, the
//! contract's PICK and PLACE prompts) is this project's choice.

use glam::DVec3;
use pvla_execution::ExecutionError;
use pvla_interface::{
    Command, ExecuteRequest, ExecuteStep, ExecutionTimings, Failure, FailureStage, GripperAction,
    GripperCommand, RobotState, SegmentPlan,
};
use pvla_motion::RobotModel;
use pvla_motion_planner::planner::{
    GoalOrientation, InProcessPlanner, JointState, PathKind, PlanPoseRequest, Planner,
    SetWorldRequest, ToolGoal, default_speeds,
};
use pvla_motion_planner::{PickPlace, PlannerConfig, PlannerError, arm_joints};
use serde_json::Value as Json;

use crate::mapping::NAME;

/// The `[executor.config.handoff]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct HandoffConfig {
    /// Approach height, carrying speeds (the planner executor's keys).
    pub planner: PlannerConfig,
    /// Rise (m) above the lowest point of the grasp segment, with the
    /// gripper closed, that hands the object to the planner.
    pub lift_m: f64,
    /// Policy calls each of the policy's segments may take.
    pub policy_calls: u32,
    /// Prompt templates of the grasp and place segments (as `prompt`).
    pub grasp_prompt: String,
    pub place_prompt: String,
}

impl Default for HandoffConfig {
    fn default() -> HandoffConfig {
        HandoffConfig {
            planner: PlannerConfig::default(),
            lift_m: 0.03,
            policy_calls: 12,
            // The Bridge contract's slot templates (examples/bridge_widowx.toml).
            grasp_prompt: "{instruction}. Pick up {source}.".into(),
            place_prompt: "{instruction}. Place it on {goal}.".into(),
        }
    }
}

const KEYS: &[&str] = &[
    "approach_height_m",
    "carry_velocity_scale",
    "carry_cartesian_speed",
    "lift_m",
    "policy_calls",
    "grasp_prompt",
    "place_prompt",
];

impl HandoffConfig {
    /// Every key optional, unknown keys refused by name.
    pub fn from_json(table: Option<&Json>) -> Result<HandoffConfig, ExecutionError> {
        let mut out = HandoffConfig::default();
        let Some(table) = table else {
            return Ok(out);
        };
        let invalid =
            |m: String| ExecutionError::InvalidConfig(format!("{NAME} config `handoff`: {m}"));
        let table = table
            .as_object()
            .ok_or_else(|| invalid(format!("must be a table, got {table}")))?;
        for (key, value) in table {
            let positive = || {
                value
                    .as_f64()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        invalid(format!("`{key}` must be a positive number, got {value}"))
                    })
            };
            let text = || {
                value
                    .as_str()
                    .map(str::to_string)
                    .ok_or_else(|| invalid(format!("`{key}` must be a string, got {value}")))
            };
            match key.as_str() {
                "approach_height_m" => out.planner.approach_height_m = positive()?,
                "carry_velocity_scale" => {
                    let v = positive()?;
                    if v > 1.0 {
                        return Err(invalid(format!("`{key}` must be at most 1, got {v}")));
                    }
                    out.planner.carry_velocity_scale = v;
                }
                "carry_cartesian_speed" => out.planner.carry_cartesian_speed = positive()?,
                "lift_m" => out.lift_m = positive()?,
                "policy_calls" => {
                    out.policy_calls = value
                        .as_u64()
                        .filter(|&n| n > 0)
                        .and_then(|n| u32::try_from(n).ok())
                        .ok_or_else(|| {
                            invalid(format!("`{key}` must be a positive integer, got {value}"))
                        })?;
                }
                "grasp_prompt" => out.grasp_prompt = text()?,
                "place_prompt" => out.place_prompt = text()?,
                _ => {
                    return Err(invalid(format!(
                        "unknown key `{key}` (known: {})",
                        KEYS.join(", ")
                    )));
                }
            }
        }
        Ok(out)
    }
}

/// Where an episode stands.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Approach,
    Grasp {
        calls: u32,
        closed: bool,
        lowest_z: f64,
    },
    Transfer,
    Place {
        calls: u32,
        opened: bool,
    },
    Retreat,
}

/// One policy call as the handoff sees it: the command of the executed
/// rows (or the recorded failure of a reply the action space cannot use)
/// and the seconds the call took.
pub struct PolicyStep {
    pub command: Result<Command, Failure>,
    pub seconds: f64,
}

/// The handoff's state across an executor's episodes.
pub struct Handoff {
    config: HandoffConfig,
    model: RobotModel,
    planner: Box<dyn Planner>,
    planner_checked: bool,
    episode: Option<(PickPlace, Stage)>,
}

impl Handoff {
    /// Planning with `pvla-motion` in this process, for the WidowX 250s.
    pub fn new(config: HandoffConfig) -> Handoff {
        let model = RobotModel::wx250s();
        let planner = Box::new(InProcessPlanner::new(model.clone()));
        Handoff {
            config,
            model,
            planner,
            planner_checked: false,
            episode: None,
        }
    }

    pub fn reset(&mut self) {
        self.episode = None;
    }

    /// The call's step: a planned segment, or one policy call through
    /// `policy` (given the prompt template of the segment).
    pub fn execute(
        &mut self,
        request: &ExecuteRequest,
        policy: &mut dyn FnMut(&str) -> Result<PolicyStep, ExecutionError>,
    ) -> Result<ExecuteStep, ExecutionError> {
        if request.step == 0 {
            let at = PickPlace::from_request(NAME, &self.model, request)?;
            self.episode = Some((at, Stage::Approach));
            self.check_planner()?;
        }
        let (at, stage) = self.episode.clone().ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{NAME}: no handoff episode started (send step 0 first)"
            ))
        })?;
        let z = tool(&request.robot)?.0.z;
        let step = match stage {
            Stage::Approach => {
                let goal = top_down(
                    at.targets.pinch,
                    at.targets.grasp_z + self.config.planner.approach_height_m,
                    at.targets.yaw,
                );
                let step = self.planned(
                    "approach",
                    &at,
                    request,
                    goal,
                    PathKind::FreeSpace,
                    &[],
                    false,
                )?;
                self.set(Stage::Grasp {
                    calls: 0,
                    closed: false,
                    lowest_z: f64::INFINITY,
                });
                step
            }
            Stage::Grasp {
                calls,
                closed,
                lowest_z,
            } => {
                let lowest_z = lowest_z.min(z);
                if closed && z - lowest_z >= self.config.lift_m {
                    self.set(Stage::Transfer);
                    return self.execute(request, policy);
                }
                if calls >= self.config.policy_calls {
                    return Ok(give_up(
                        FailureStage::Grasp,
                        format!(
                            "{NAME} handoff: the policy did not close the gripper and lift {} m within {} calls after the planned approach",
                            self.config.lift_m, self.config.policy_calls
                        ),
                    ));
                }
                let (step, openings) = policy_step(policy(&self.config.grasp_prompt.clone())?);
                self.set(Stage::Grasp {
                    calls: calls + 1,
                    closed: closed || openings.iter().any(|o| *o < 0.5),
                    lowest_z,
                });
                step
            }
            Stage::Transfer => {
                let goal = top_down(
                    at.targets.place,
                    at.targets.release_z + self.config.planner.approach_height_m,
                    at.targets.yaw,
                );
                let step = self.planned(
                    "transfer",
                    &at,
                    request,
                    goal,
                    PathKind::FreeSpace,
                    &at.source,
                    true,
                )?;
                self.set(Stage::Place {
                    calls: 0,
                    opened: false,
                });
                step
            }
            Stage::Place { calls, opened } => {
                if opened {
                    self.set(Stage::Retreat);
                    return self.execute(request, policy);
                }
                if calls >= self.config.policy_calls {
                    return Ok(give_up(
                        FailureStage::Place,
                        format!(
                            "{NAME} handoff: the policy did not open the gripper within {} calls after the planned transfer",
                            self.config.policy_calls
                        ),
                    ));
                }
                let (step, openings) = policy_step(policy(&self.config.place_prompt.clone())?);
                self.set(Stage::Place {
                    calls: calls + 1,
                    opened: openings.iter().any(|o| *o >= 0.5),
                });
                step
            }
            Stage::Retreat => {
                let (position, xyzw) = tool(&request.robot)?;
                let goal = ToolGoal {
                    position: (position + DVec3::Z * self.config.planner.approach_height_m)
                        .to_array(),
                    orientation: GoalOrientation::Exact { xyzw },
                };
                let mut excluded = at.source.clone();
                excluded.extend(&at.goal);
                let mut step = self.planned(
                    "retreat",
                    &at,
                    request,
                    goal,
                    PathKind::StraightLine,
                    &excluded,
                    false,
                )?;
                // Open as the planner executor's release does: the world
                // waits for the fingers before the tool leaves.
                step.commands.insert(
                    0,
                    Command::Gripper(GripperCommand {
                        action: GripperAction::Open,
                        force_limit_n: None,
                        opening_m: None,
                    }),
                );
                step.done = true;
                step
            }
        };
        Ok(step)
    }

    fn set(&mut self, stage: Stage) {
        if let Some((_, s)) = self.episode.as_mut() {
            *s = stage;
        }
    }

    /// Asks the planner once whether it plans the WidowX's joints.
    fn check_planner(&mut self) -> Result<(), ExecutionError> {
        if self.planner_checked {
            return Ok(());
        }
        let d = self.planner.describe().map_err(planner_error)?;
        if d.joint_names != self.model.joint_names() {
            return Err(ExecutionError::InvalidConfig(format!(
                "{NAME} handoff: planner `{}` plans joints {:?}, the WidowX's are {:?}",
                d.planner,
                d.joint_names,
                self.model.joint_names()
            )));
        }
        self.planner_checked = true;
        Ok(())
    }

    /// One planned segment: its trajectory, or the recorded planning failure
    /// naming the segment and the planner's status.
    #[allow(clippy::too_many_arguments)]
    fn planned(
        &mut self,
        segment: &str,
        at: &PickPlace,
        request: &ExecuteRequest,
        goal: ToolGoal,
        path: PathKind,
        excluded: &[usize],
        carrying: bool,
    ) -> Result<ExecuteStep, ExecutionError> {
        let (velocity_scale, cartesian_speed) = if carrying {
            (
                self.config.planner.carry_velocity_scale,
                self.config.planner.carry_cartesian_speed,
            )
        } else {
            default_speeds()
        };
        let plan_request = PlanPoseRequest {
            start: JointState {
                joint_names: self.model.joint_names(),
                positions: arm_joints(NAME, &self.model, &request.robot)?,
            },
            goal,
            path,
            velocity_scale,
            cartesian_speed,
        };
        self.planner
            .set_world(&SetWorldRequest {
                cuboids: at.obstacles_without(excluded),
            })
            .map_err(planner_error)?;
        let plan = self
            .planner
            .plan_pose(&plan_request)
            .map_err(planner_error)?;
        let plans = vec![SegmentPlan {
            segment: segment.to_string(),
            status: plan.status.clone(),
            solve_time_s: plan.solve_time_s,
        }];
        let step = match plan.trajectory {
            Some(t) if plan.success() => ExecuteStep::proceed(vec![Command::JointTrajectory(t)]),
            _ => ExecuteStep::give_up(Failure {
                stage: FailureStage::Planning,
                reason: format!("{NAME} handoff `{segment}`: {}", plan.status),
            }),
        };
        let timings = ExecutionTimings::planning(plan.solve_time_s);
        Ok(step.timed(timings).planned(plans))
    }
}

fn planner_error(e: PlannerError) -> ExecutionError {
    match e {
        PlannerError::InvalidRequest { .. } => {
            ExecutionError::InvalidRequest(format!("{NAME} handoff: {e}"))
        }
        other => ExecutionError::Internal {
            executor: NAME.into(),
            message: format!("handoff: {other}"),
        },
    }
}

fn give_up(stage: FailureStage, reason: String) -> ExecuteStep {
    ExecuteStep::give_up(Failure { stage, reason })
}

/// The step of a policy call and the gripper openings (world convention:
/// 1 open, 0 closed) of its executed rows.
fn policy_step(step: PolicyStep) -> (ExecuteStep, Vec<f64>) {
    let openings = match &step.command {
        Ok(Command::EndEffectorDeltas(d)) => d.actions.iter().map(|a| a[6]).collect(),
        Ok(Command::JointVelocities(v)) => v.gripper.clone(),
        Ok(Command::Gripper(g)) => vec![if g.action == GripperAction::Open {
            1.0
        } else {
            0.0
        }],
        Ok(Command::JointTrajectory(_)) | Err(_) => Vec::new(),
    };
    let timings = ExecutionTimings::planning(step.seconds);
    (ExecuteStep::next(step.command).timed(timings), openings)
}

/// The tool's position and orientation (xyzw) as the world reports them.
fn tool(robot: &RobotState) -> Result<(DVec3, [f64; 4]), ExecutionError> {
    let pose = robot.end_effector.ok_or_else(|| {
        ExecutionError::InvalidRequest(format!(
            "{NAME} handoff: the world reports no end-effector pose, which the handoff needs"
        ))
    })?;
    Ok((DVec3::from_array(pose.position), pose.orientation_xyzw))
}

fn top_down(xy: DVec3, z: f64, yaw: f64) -> ToolGoal {
    ToolGoal {
        position: [xy.x, xy.y, z],
        orientation: GoalOrientation::TopDown { yaw: Some(yaw) },
    }
}
