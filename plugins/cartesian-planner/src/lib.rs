//! The built-in Cartesian planner executor (`cartesian-planner`): a PICK
//! grasp and a PLACE point become end-effector deltas, servoed on the tool
//! pose the world reports.
//!
//! Why a second planner: a robot driven by an end-effector controller
//! (LIBERO's Panda behind robosuite's operational-space controller, which
//! takes pose deltas at 20 Hz) needs no joint-space plan from us, and so no
//! kinematic model of its arm: the world's controller does the inverse
//! kinematics. The executor works for any world that reports the tool pose
//! (`RobotState::end_effector`) and accepts `end_effector_deltas` and
//! `gripper` commands: the WidowX sim as well (its deltas go through its own
//! IK), which is how it is tested on real physics without LIBERO installed.
//!
//! Segments, as the joint-space `motion-planner`: open, approach above the
//! grasp, descend, close, lift, transfer above the place point, lower,
//! release, retreat. The grasp and place heights come from
//! [`PickPlaceTargets`] (`pvla_executors::pick_place`), so both planners put
//! the tool at the same places.
//! Each move is a straight line at most `speed_m_s` fast (`carry_speed_m_s`
//! with the object in the gripper), turning at most
//! `turn_rad_s`, sent as `rows_per_call` rows per call and re-aimed at each
//! call from the pose the world reports (a closed loop: a controller that
//! lags or undershoots is corrected on the next call). A move ends when the
//! tool is within `tolerance_m` and `turn_tolerance_rad` of its goal, or
//! when it has stopped (less than 1 mm and 0.01 rad nearer over a call) within
//! `settle_tolerance_m` (a finger resting on the table, an offset the
//! controller holds); stopped further away, or not there after
//! `max_calls_per_segment` calls, the episode fails at that segment's stage.
//!
//! The fingers open fully before the approach, or only to the grasp's
//! opening (with `finger_span_m`, the gripper's full opening, set: a bowl's
//! rim grasp, whose inner finger would otherwise reach the middle of the
//! bowl).
//!
//! At the grasp the tool is turned about the vertical to the grasp's yaw,
//! keeping the tilt it starts with (`orientation = "keep_tilt"`, the
//! default), or turned exactly top-down (`"top_down"`).
//!
//! It avoids no obstacles (it describes no `collision_aware` capability):
//! moves between the approach and transfer heights are straight lines in
//! the free space above the table, which is what LIBERO's pick-and-place
//! scenes and the Bridge tasks leave free. The tool frame is the robot's:
//! `approach_axis` is the tool-frame axis that points out of the gripper
//! (down, at a top-down grasp) and `closing_axis` the one the jaws close
//! along (`approach_axis` is used by `"top_down"` only); the WidowX 250s (`ee_gripper_link`) has `[1, 0, 0]` and
//! `[0, 1, 0]`, LIBERO's Panda (`gripper0_grip_site`) `[0, 0, 1]` and
//! `[0, 1, 0]`.

use std::time::Instant;

use glam::{DMat3, DQuat, DVec3, EulerRot};
use pvla_executors::pick_place::PickPlaceTargets;
use pvla_executors::{BuiltinExecutor, Executor, ExecutorError, FromConfig};
use pvla_interface::{
    Command, CommandKind, ConsumedSlot, EndEffectorDeltas, EpisodeSpec, ExecuteRequest,
    ExecuteStep, ExecutionTimings, ExecutorDescription, ExecutorKind, Failure, FailureStage,
    GeometryKind, GripperAction, GripperCommand, Pose, SegmentPlan,
};

/// Executor name in the built-in registry.
pub const NAME: &str = "cartesian-planner";

/// A move has stopped when a call brought the tool less than this much
/// closer and turned it less than [`STOPPED_RAD`] nearer its goal.
const STOPPED_M: f64 = 0.001;
const STOPPED_RAD: f64 = 0.01;

/// How the tool is oriented at the grasp (and kept through the carry).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraspOrientation {
    /// The start orientation turned about the vertical to the grasp's yaw:
    /// the tilt the arm starts with is kept (`"keep_tilt"`, the default; a
    /// 6-joint WidowX reaches far layouts only with its natural tilt).
    KeepTilt,
    /// Exactly top-down, the approach axis pointing down (`"top_down"`).
    TopDown,
}

/// Settings from the pipeline's `[executor] config` table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianConfig {
    /// How the tool is oriented at the grasp.
    pub orientation: GraspOrientation,
    /// Tool-frame axis pointing out of the gripper (unit).
    pub approach_axis: DVec3,
    /// Tool-frame axis the jaws close along (unit, perpendicular to `approach_axis`).
    pub closing_axis: DVec3,
    /// Height of the approach and transfer poses above the grasp / release.
    pub approach_height_m: f64,
    /// Lift after closing.
    pub lift_height_m: f64,
    /// Top tool speed, m/s.
    pub speed_m_s: f64,
    /// Top tool speed while carrying, m/s: a friction grasp slips under the
    /// accelerations of a fast move.
    pub carry_speed_m_s: f64,
    /// Top tool turn rate, rad/s.
    pub turn_rad_s: f64,
    /// Control rate of the deltas sent, Hz.
    pub rate_hz: f64,
    /// Delta rows per call (the loop is closed once per call).
    pub rows_per_call: u32,
    /// A move is done within this distance of its goal...
    pub tolerance_m: f64,
    /// ...and this angle.
    pub turn_tolerance_rad: f64,
    /// A move that has stopped this close to its goal is done too.
    pub settle_tolerance_m: f64,
    /// Calls one move may take.
    pub max_calls_per_segment: u32,
    /// The fingers' full opening, metres (`finger_span_m`). When set, the
    /// fingers open only to the grasp's opening before the approach (a
    /// gripper command with `opening_m`, and rows whose gripper column is
    /// that opening over the span until the close), so the inner finger of
    /// a rim grasp stays near the wall; unset (the default), fully. The
    /// world must accept a gripper `opening_m`.
    pub finger_span_m: Option<f64>,
}

impl CartesianConfig {
    /// The keys [`CartesianConfig::from_json`] reads.
    pub const KEYS: [&str; 15] = [
        "orientation",
        "approach_axis",
        "closing_axis",
        "approach_height_m",
        "lift_height_m",
        "speed_m_s",
        "carry_speed_m_s",
        "turn_rad_s",
        "rate_hz",
        "rows_per_call",
        "tolerance_m",
        "turn_tolerance_rad",
        "settle_tolerance_m",
        "max_calls_per_segment",
        "finger_span_m",
    ];

    /// A configuration for a robot with these tool axes and the defaults
    /// for everything else (the start tilt kept, 8 cm approach, 10 cm lift, 10 cm/s, 5 cm/s
    /// carrying, 1 rad/s,
    /// 20 Hz, 10 rows a call, 5 mm and 0.05 rad, settled within 2 cm, 60
    /// calls a move).
    pub fn for_tool(
        approach_axis: DVec3,
        closing_axis: DVec3,
    ) -> Result<CartesianConfig, ExecutorError> {
        let unit = |v: DVec3, key: &str| {
            let n = v.length();
            if v.is_finite() && n > 1e-9 {
                Ok(v / n)
            } else {
                Err(ExecutorError::InvalidConfig(format!(
                    "{NAME} config `{key}` must be a non-zero finite vector, got {v}"
                )))
            }
        };
        let (a, c) = (
            unit(approach_axis, "approach_axis")?,
            unit(closing_axis, "closing_axis")?,
        );
        if a.dot(c).abs() > 1e-3 {
            return Err(ExecutorError::InvalidConfig(format!(
                "{NAME} config `approach_axis` {a} and `closing_axis` {c} must be perpendicular"
            )));
        }
        Ok(CartesianConfig {
            orientation: GraspOrientation::KeepTilt,
            approach_axis: a,
            closing_axis: c,
            approach_height_m: 0.08,
            lift_height_m: 0.10,
            speed_m_s: 0.10,
            carry_speed_m_s: 0.05,
            turn_rad_s: 1.0,
            rate_hz: 20.0,
            rows_per_call: 10,
            tolerance_m: 0.005,
            turn_tolerance_rad: 0.05,
            settle_tolerance_m: 0.02,
            max_calls_per_segment: 60,
            finger_span_m: None,
        })
    }

    /// Parse the config table: `approach_axis` and `closing_axis` are
    /// required (they depend on the robot), the rest optional; unknown keys
    /// are refused.
    pub fn from_json(config: &serde_json::Value) -> Result<CartesianConfig, ExecutorError> {
        let table = config.as_object().ok_or_else(|| {
            ExecutorError::InvalidConfig(format!(
                "{NAME} config must be a table with `approach_axis` and `closing_axis`, got {config}"
            ))
        })?;
        let axis = |key: &str| -> Result<DVec3, ExecutorError> {
            let value = table.get(key).ok_or_else(|| {
                ExecutorError::InvalidConfig(format!(
                    "{NAME} config needs `{key}`, a tool-frame axis of the robot \
                     (WidowX 250s: approach_axis = [1, 0, 0], closing_axis = [0, 1, 0]; \
                     LIBERO's Panda: [0, 0, 1] and [0, 1, 0])"
                ))
            })?;
            serde_json::from_value::<[f64; 3]>(value.clone())
                .map(DVec3::from_array)
                .map_err(|_| {
                    ExecutorError::InvalidConfig(format!(
                        "{NAME} config `{key}` must be an array of three numbers, got {value}"
                    ))
                })
        };
        let mut out = CartesianConfig::for_tool(axis("approach_axis")?, axis("closing_axis")?)?;
        for (key, value) in table {
            let count = || {
                value
                    .as_u64()
                    .filter(|n| (1..=u64::from(u32::MAX)).contains(n))
                    .map(|n| n as u32)
                    .ok_or_else(|| {
                        ExecutorError::InvalidConfig(format!(
                            "{NAME} config `{key}` must be a whole number of at least 1, got {value}"
                        ))
                    })
            };
            let number = match key.as_str() {
                "approach_axis" | "closing_axis" => continue,
                "orientation" => {
                    out.orientation = match value.as_str() {
                        Some("keep_tilt") => GraspOrientation::KeepTilt,
                        Some("top_down") => GraspOrientation::TopDown,
                        _ => {
                            return Err(ExecutorError::InvalidConfig(format!(
                                "{NAME} config `orientation` must be \"keep_tilt\" or \"top_down\", got {value}"
                            )));
                        }
                    };
                    continue;
                }
                "rows_per_call" => {
                    out.rows_per_call = count()?;
                    continue;
                }
                "finger_span_m" => out.finger_span_m.insert(0.0),
                "max_calls_per_segment" => {
                    out.max_calls_per_segment = count()?;
                    continue;
                }
                "approach_height_m" => &mut out.approach_height_m,
                "lift_height_m" => &mut out.lift_height_m,
                "speed_m_s" => &mut out.speed_m_s,
                "carry_speed_m_s" => &mut out.carry_speed_m_s,
                "turn_rad_s" => &mut out.turn_rad_s,
                "rate_hz" => &mut out.rate_hz,
                "tolerance_m" => &mut out.tolerance_m,
                "turn_tolerance_rad" => &mut out.turn_tolerance_rad,
                "settle_tolerance_m" => &mut out.settle_tolerance_m,
                _ => {
                    return Err(ExecutorError::InvalidConfig(format!(
                        "unknown key `{key}` in {NAME} config (known: {})",
                        CartesianConfig::KEYS.join(", ")
                    )));
                }
            };
            *number = value
                .as_f64()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    ExecutorError::InvalidConfig(format!(
                        "{NAME} config `{key}` must be a positive number, got {value}"
                    ))
                })?;
        }
        if out.settle_tolerance_m < out.tolerance_m {
            return Err(ExecutorError::InvalidConfig(format!(
                "{NAME} config `settle_tolerance_m` ({}) must be at least `tolerance_m` ({})",
                out.settle_tolerance_m, out.tolerance_m
            )));
        }
        Ok(out)
    }

    /// Up to `rows_per_call` delta rows from `from` straight towards `to`,
    /// each within `speed_m_s` and the turn limit; the gripper held at
    /// `gripper`.
    pub fn rows_towards(
        &self,
        from: &Pose,
        to: (DVec3, DQuat),
        speed_m_s: f64,
        gripper: f64,
    ) -> Vec<[f64; 7]> {
        let step_m = speed_m_s / self.rate_hz;
        let step_rad = self.turn_rad_s / self.rate_hz;
        let mut p = DVec3::from_array(from.position);
        let mut r = DQuat::from_array(from.orientation_xyzw).normalize();
        let mut rows = Vec::new();
        for _ in 0..self.rows_per_call {
            let dp = to.0 - p;
            let d = dp.length();
            let mv = if d > step_m { dp * (step_m / d) } else { dp };
            // The turn still to make, in the robot frame (deltas rotate the
            // tool about robot axes), the short way round.
            let mut err = (to.1 * r.inverse()).normalize();
            if err.w < 0.0 {
                err = -err;
            }
            let angle = DQuat::IDENTITY.angle_between(err);
            let turn = if angle > step_rad {
                DQuat::IDENTITY.slerp(err, step_rad / angle)
            } else {
                err
            };
            // Rows are extrinsic roll, pitch, yaw: turn = Rz(yaw) Ry(pitch) Rx(roll).
            let (yaw, pitch, roll) = turn.to_euler(EulerRot::ZYX);
            rows.push([mv.x, mv.y, mv.z, roll, pitch, yaw, gripper]);
            p += mv;
            r = (turn * r).normalize();
            if d <= step_m && angle <= step_rad {
                break;
            }
        }
        rows
    }

    /// The tool orientation of a top-down grasp whose jaws close along
    /// world `closing` (horizontal, unit): the approach axis points down.
    fn top_down(&self, closing: DVec3) -> DQuat {
        let tool = DMat3::from_cols(
            self.approach_axis,
            self.closing_axis,
            self.approach_axis.cross(self.closing_axis),
        );
        let world = DMat3::from_cols(-DVec3::Z, closing, (-DVec3::Z).cross(closing));
        DQuat::from_mat3(&(world * tool.transpose())).normalize()
    }

    /// The top-down grasp orientation for `yaw` nearer to `current`: a
    /// parallel gripper closing along k or -k makes the same grasp.
    pub fn grasp_orientation(&self, yaw: f64, current: DQuat) -> DQuat {
        let k = DVec3::new(-yaw.sin(), yaw.cos(), 0.0);
        let (a, b) = (self.top_down(k), self.top_down(-k));
        if current.angle_between(a) <= current.angle_between(b) {
            a
        } else {
            b
        }
    }

    /// `current` turned about the vertical until its jaws close along the
    /// grasp's yaw (or yaw + pi, whichever is nearer): the tilt the arm
    /// starts with is kept.
    pub fn yaw_only_orientation(&self, yaw: f64, current: DQuat) -> DQuat {
        let c = current * self.closing_axis;
        let now = (-c.x).atan2(c.y);
        let mut d = (yaw - now).rem_euclid(std::f64::consts::PI);
        if d > std::f64::consts::FRAC_PI_2 {
            d -= std::f64::consts::PI;
        }
        (DQuat::from_rotation_z(d) * current).normalize()
    }
}

/// The segments of a pick-and-place, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Segment {
    Open,
    Approach,
    Descend,
    Close,
    Lift,
    Transfer,
    Lower,
    Release,
    Retreat,
}

impl Segment {
    const ORDER: [Segment; 9] = [
        Segment::Open,
        Segment::Approach,
        Segment::Descend,
        Segment::Close,
        Segment::Lift,
        Segment::Transfer,
        Segment::Lower,
        Segment::Release,
        Segment::Retreat,
    ];

    fn name(self) -> &'static str {
        match self {
            Segment::Open => "open",
            Segment::Approach => "approach",
            Segment::Descend => "descend",
            Segment::Close => "close",
            Segment::Lift => "lift",
            Segment::Transfer => "transfer",
            Segment::Lower => "lower",
            Segment::Release => "release",
            Segment::Retreat => "retreat",
        }
    }

    /// The stage a failure of this segment is counted at.
    fn stage(self) -> FailureStage {
        match self {
            Segment::Open | Segment::Approach | Segment::Descend | Segment::Close => {
                FailureStage::Grasp
            }
            Segment::Lift | Segment::Transfer => FailureStage::Transfer,
            Segment::Lower | Segment::Release | Segment::Retreat => FailureStage::Place,
        }
    }

    /// The gripper command of a gripper segment.
    fn gripper(self) -> Option<GripperAction> {
        match self {
            Segment::Open | Segment::Release => Some(GripperAction::Open),
            Segment::Close => Some(GripperAction::Close),
            _ => None,
        }
    }

    /// Whether the object is in the gripper during the move.
    fn carrying(self) -> bool {
        matches!(self, Segment::Lift | Segment::Transfer | Segment::Lower)
    }
}

/// One episode's goals and progress.
#[derive(Debug, Clone)]
struct Episode {
    /// The tool orientation of the grasp, kept through the carry.
    orientation: DQuat,
    targets: PickPlaceTargets,
    next: usize,
    /// Calls spent on the current move, and its distance and angle to the
    /// goal at the last one.
    calls: u32,
    last_error: Option<(f64, f64)>,
}

impl Episode {
    /// The gripper column of move `segment`'s rows when not carrying: the
    /// grasp's opening over the span before the close (`finger_span_m`
    /// set), else fully open.
    fn opening(&self, cfg: &CartesianConfig, segment: Segment) -> f64 {
        match cfg.finger_span_m {
            Some(span) if matches!(segment, Segment::Approach | Segment::Descend) => {
                (self.targets.opening_m / span).clamp(0.0, 1.0)
            }
            _ => 1.0,
        }
    }

    /// Where move `segment` takes the tool.
    fn goal(&self, cfg: &CartesianConfig, segment: Segment) -> DVec3 {
        let t = &self.targets;
        let at = |p: DVec3, z: f64| DVec3::new(p.x, p.y, z);
        let lift_z = t.grasp_z + cfg.lift_height_m;
        match segment {
            Segment::Approach => at(t.pinch, t.grasp_z + cfg.approach_height_m),
            Segment::Descend => at(t.pinch, t.grasp_z),
            Segment::Lift => at(t.pinch, lift_z),
            Segment::Transfer => at(t.place, lift_z.max(t.release_z + cfg.approach_height_m)),
            Segment::Lower => at(t.place, t.release_z),
            _ => at(t.place, t.release_z + cfg.approach_height_m),
        }
    }
}

/// The Cartesian planner executor.
pub struct CartesianPlanner {
    cfg: CartesianConfig,
    episode: Option<Episode>,
}

impl CartesianPlanner {
    pub fn new(cfg: CartesianConfig) -> CartesianPlanner {
        CartesianPlanner { cfg, episode: None }
    }

    /// The commands of this call, or the failure that ends the episode.
    fn next_commands(
        &mut self,
        tool: &Pose,
        plans: &mut Vec<SegmentPlan>,
    ) -> Result<Option<Command>, Failure> {
        let cfg = self.cfg;
        let Some(episode) = self.episode.as_mut() else {
            return Err(Failure {
                stage: FailureStage::Other,
                reason: format!("{NAME}: execute before step 0 set the episode up"),
            });
        };
        let done = |episode: &mut Episode, plans: &mut Vec<SegmentPlan>, segment: Segment| {
            plans.push(SegmentPlan {
                segment: segment.name().into(),
                status: SegmentPlan::SUCCESS.into(),
                solve_time_s: 0.0,
            });
            episode.next += 1;
            episode.calls = 0;
            episode.last_error = None;
        };
        while let Some(&segment) = Segment::ORDER.get(episode.next) {
            if let Some(action) = segment.gripper() {
                done(episode, plans, segment);
                // Only the first opening (before the approach) is to the
                // grasp's width; the release opens fully.
                let to_grasp = cfg.finger_span_m.is_some() && segment == Segment::Open;
                return Ok(Some(Command::Gripper(GripperCommand {
                    action,
                    force_limit_n: None,
                    opening_m: to_grasp.then_some(episode.targets.opening_m),
                })));
            }
            let goal = (episode.goal(&cfg, segment), episode.orientation);
            let here = DVec3::from_array(tool.position);
            let error_m = here.distance(goal.0);
            let turn = DQuat::from_array(tool.orientation_xyzw)
                .normalize()
                .angle_between(goal.1);
            let stopped = episode
                .last_error
                .is_some_and(|(m, rad)| m - error_m < STOPPED_M && rad - turn < STOPPED_RAD);
            if error_m <= cfg.tolerance_m && turn <= cfg.turn_tolerance_rad
                || stopped && error_m <= cfg.settle_tolerance_m
            {
                done(episode, plans, segment);
                continue;
            }
            let mut fail = |why: String| {
                plans.push(SegmentPlan {
                    segment: segment.name().into(),
                    status: why.clone(),
                    solve_time_s: 0.0,
                });
                Failure {
                    stage: segment.stage(),
                    reason: format!("{NAME}: {} {why}", segment.name()),
                }
            };
            if stopped {
                return Err(fail(format!(
                    "stopped {error_m:.3} m from its goal (settle tolerance {} m)",
                    cfg.settle_tolerance_m
                )));
            }
            if episode.calls >= cfg.max_calls_per_segment {
                return Err(fail(format!(
                    "still {error_m:.3} m and {turn:.3} rad from its goal after {} calls",
                    cfg.max_calls_per_segment
                )));
            }
            episode.calls += 1;
            episode.last_error = Some((error_m, turn));
            // Rows hold the gripper target: 0 closed while carrying, 1 open.
            let (speed, gripper) = if segment.carrying() {
                (cfg.carry_speed_m_s, 0.0)
            } else {
                (cfg.speed_m_s, episode.opening(&cfg, segment))
            };
            let actions = cfg.rows_towards(tool, goal, speed, gripper);
            return Ok(Some(Command::EndEffectorDeltas(EndEffectorDeltas {
                rate_hz: cfg.rate_hz,
                actions,
            })));
        }
        Ok(None)
    }
}

impl Executor for CartesianPlanner {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Planner,
            slots: vec![
                ConsumedSlot {
                    slot: "pick".into(),
                    kind: GeometryKind::Point,
                    grasp: true,
                },
                ConsumedSlot {
                    slot: "place".into(),
                    kind: GeometryKind::Point,
                    grasp: false,
                },
            ],
            commands: vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper],
            observe_every_step: false,
            capabilities: Vec::new(),
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutorError> {
        self.episode = None;
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutorError> {
        let started = Instant::now();
        let tool = request.robot.end_effector.ok_or_else(|| {
            ExecutorError::InvalidRequest(format!(
                "{NAME} servos on the tool pose, but the robot state carries no `end_effector` \
                 (the world does not report it)"
            ))
        })?;
        if !(tool.position.iter().chain(&tool.orientation_xyzw)).all(|v| v.is_finite()) {
            return Err(ExecutorError::InvalidRequest(format!(
                "{NAME}: the reported tool pose {tool:?} is not finite"
            )));
        }
        if request.step == 0 {
            let targets = PickPlaceTargets::from_request(NAME, request)?;
            let current = DQuat::from_array(tool.orientation_xyzw).normalize();
            self.episode = Some(Episode {
                orientation: match self.cfg.orientation {
                    GraspOrientation::KeepTilt => {
                        self.cfg.yaw_only_orientation(targets.yaw, current)
                    }
                    GraspOrientation::TopDown => self.cfg.grasp_orientation(targets.yaw, current),
                },
                targets,
                next: 0,
                calls: 0,
                last_error: None,
            });
        }
        let mut plans = Vec::new();
        let next = self.next_commands(&tool, &mut plans);
        let timings = ExecutionTimings {
            planning_s: started.elapsed().as_secs_f64(),
            execution_s: 0.0,
        };
        Ok(match next {
            Ok(Some(command)) => ExecuteStep {
                commands: vec![command],
                done: false,
                failure: None,
                timings,
                plans,
            },
            Ok(None) => ExecuteStep {
                commands: Vec::new(),
                done: true,
                failure: None,
                timings,
                plans,
            },
            Err(failure) => ExecuteStep {
                commands: Vec::new(),
                done: true,
                failure: Some(failure),
                timings,
                plans,
            },
        })
    }
}

impl FromConfig for CartesianPlanner {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutorError> {
        Ok(CartesianPlanner::new(CartesianConfig::from_json(config)?))
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutorError> {
    Ok(Box::new(CartesianPlanner::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });

// The cdylib is a C ABI executor plugin with `--features plugin` (see
// Cargo.toml for why that is not a default).
#[cfg(feature = "plugin")]
pvla_executors::export_executor!(CartesianPlanner);

#[cfg(test)]
mod tests {
    use super::*;
    use pvla_interface::{CollisionWorld, GraspPose, GraspSource, RobotState, SlotTarget};
    use serde_json::json;

    fn widowx() -> CartesianConfig {
        CartesianConfig::for_tool(DVec3::X, DVec3::Y).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn config_errors_name_the_key() {
        let err = |v: serde_json::Value| match CartesianConfig::from_json(&v) {
            Err(e) => e.to_string(),
            Ok(c) => panic!("accepted {v}: {c:?}"),
        };
        assert!(err(json!({"closing_axis": [0, 1, 0]})).contains("`approach_axis`"));
        assert!(
            err(json!({"approach_axis": [1, 0], "closing_axis": [0, 1, 0]}))
                .contains("three numbers")
        );
        assert!(
            err(json!({"approach_axis": [1, 0, 0], "closing_axis": [1, 1, 0]}))
                .contains("perpendicular")
        );
        let axes = json!({"approach_axis": [0, 0, 1], "closing_axis": [0, 2, 0]});
        let with = |k: &str, v: serde_json::Value| {
            let mut t = axes.clone();
            t[k] = v;
            t
        };
        assert!(err(with("speed_m_s", json!(-1))).contains("`speed_m_s`"));
        assert!(err(with("rows_per_call", json!(0))).contains("`rows_per_call`"));
        assert!(err(with("tolerence_m", json!(0.01))).contains("unknown key `tolerence_m`"));
        assert!(err(with("settle_tolerance_m", json!(0.001))).contains("settle_tolerance_m"));
        let c = CartesianConfig::from_json(&with("rate_hz", json!(10)))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.rate_hz, 10.0);
        assert_eq!(c.closing_axis, DVec3::Y, "axes are normalized");
    }

    #[test]
    fn the_grasp_orientation_points_the_approach_axis_down_and_closes_along_the_yaw() {
        for (approach, closing) in [(DVec3::X, DVec3::Y), (DVec3::Z, DVec3::Y)] {
            let cfg =
                CartesianConfig::for_tool(approach, closing).unwrap_or_else(|e| panic!("{e}"));
            for yaw in [-1.2, 0.0, 0.4, 1.5] {
                let q = cfg.grasp_orientation(yaw, DQuat::IDENTITY);
                assert!((q * approach).distance(-DVec3::Z) < 1e-9, "{yaw}");
                let k = DVec3::new(-f64::sin(yaw), yaw.cos(), 0.0);
                assert!((q * closing).cross(k).length() < 1e-9, "{yaw}");
            }
        }
        // Of the two equivalent grasps, the one nearer the current orientation.
        let cfg = widowx();
        let a = cfg.grasp_orientation(0.3, DQuat::IDENTITY);
        let flipped = DQuat::from_rotation_z(std::f64::consts::PI) * a;
        assert!(cfg.grasp_orientation(0.3, flipped).angle_between(flipped) < 1e-9);
    }

    #[test]
    fn keep_tilt_turns_about_the_vertical_only() {
        let cfg = widowx();
        let start = DQuat::from_rotation_z(0.3) * DQuat::from_rotation_y(1.2);
        for yaw in [-1.4, -0.2, 0.0, 0.9, 1.5] {
            let q = cfg.yaw_only_orientation(yaw, start);
            // The tilt is the start's: the approach axis keeps its height.
            assert!(((q * DVec3::X).z - (start * DVec3::X).z).abs() < 1e-12);
            let c = q * DVec3::Y;
            let k = DVec3::new(-f64::sin(yaw), yaw.cos(), 0.0);
            let horizontal = DVec3::new(c.x, c.y, 0.0).normalize();
            assert!(horizontal.cross(k).length() < 1e-9, "{yaw}: {c}");
            // The nearer of yaw and yaw + pi: at most a quarter turn.
            assert!(q.angle_between(start) <= std::f64::consts::FRAC_PI_2 + 1e-9);
        }
        let e = CartesianConfig::from_json(&json!({
            "approach_axis": [1, 0, 0], "closing_axis": [0, 1, 0], "orientation": "down"
        }))
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert!(e.contains("`orientation`"), "{e}");
    }

    /// The tool pose after `rows`, as an ideal end-effector controller moves it.
    fn integrate(pose: &mut Pose, rows: &[[f64; 7]]) {
        for r in rows {
            let turn = DQuat::from_euler(EulerRot::ZYX, r[5], r[4], r[3]);
            let q = (turn * DQuat::from_array(pose.orientation_xyzw)).normalize();
            pose.orientation_xyzw = q.to_array();
            for (p, d) in pose.position.iter_mut().zip(r) {
                *p += d;
            }
        }
    }

    #[test]
    fn rows_respect_the_limits_and_reach_the_goal() {
        let cfg = widowx();
        let mut pose = Pose {
            position: [0.2, 0.1, 0.2],
            orientation_xyzw: DQuat::from_rotation_y(1.2).to_array(),
        };
        let goal = (
            DVec3::new(0.35, -0.05, 0.05),
            cfg.grasp_orientation(0.5, DQuat::IDENTITY),
        );
        let (step_m, step_rad) = (0.1 / 20.0, 1.0 / 20.0);
        for _ in 0..20 {
            let rows = cfg.rows_towards(&pose, goal, 0.1, 1.0);
            assert!(!rows.is_empty() && rows.len() <= 10);
            for r in &rows {
                assert!(DVec3::new(r[0], r[1], r[2]).length() <= step_m + 1e-12);
                let turn = DQuat::from_euler(EulerRot::ZYX, r[5], r[4], r[3]);
                assert!(DQuat::IDENTITY.angle_between(turn) <= step_rad + 1e-9);
                assert_eq!(r[6], 1.0);
            }
            integrate(&mut pose, &rows);
        }
        assert!(DVec3::from_array(pose.position).distance(goal.0) < 1e-9);
        assert!(
            DQuat::from_array(pose.orientation_xyzw).angle_between(goal.1) < 1e-6,
            "{pose:?}"
        );
    }

    fn request(step: u32, tool: Pose) -> ExecuteRequest {
        let grasp = GraspPose {
            position: [0.30, 0.05, 0.02],
            closing_axis: [0.0, 1.0, 0.0],
            yaw: 0.0,
            object_width_m: 0.03,
            opening_m: 0.05,
            support_z: 0.0,
            surface_z: 0.04,
            source: GraspSource::Perception,
            object_centre: None,
        };
        let target = |slot: &str, position: [f64; 3], grasp| SlotTarget {
            slot: slot.into(),
            head: "test".into(),
            kind: GeometryKind::Point,
            position,
            orientation_xyzw: None,
            image_point: [0.5, 0.5],
            heatmap: None,
            trajectory: None,
            grasp,
        };
        ExecuteRequest {
            step,
            targets: vec![
                target("pick", [0.30, 0.05, 0.04], Some(grasp)),
                target("place", [0.25, -0.10, 0.0], None),
            ],
            robot: RobotState {
                joint_names: Vec::new(),
                positions: Vec::new(),
                end_effector: Some(tool),
            },
            observation: None,
            collision: CollisionWorld::empty(),
        }
    }

    /// Drives the planner against an ideal end-effector controller whose
    /// tool cannot go below `floor_z`; the commands' kinds in order and the
    /// last step.
    fn run(floor_z: f64) -> (Vec<String>, ExecuteStep) {
        let start = Pose {
            position: [0.2, 0.0, 0.2],
            orientation_xyzw: DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2).to_array(),
        };
        let (kinds, last, _) = run_from(start, floor_z);
        (kinds, last)
    }

    /// As [`run`] from tool pose `start`; also the tool pose when the jaws close.
    fn run_from(start: Pose, floor_z: f64) -> (Vec<String>, ExecuteStep, Option<Pose>) {
        let mut planner = CartesianPlanner::new(widowx());
        let mut tool = start;
        let mut at_close = None;
        let mut kinds = Vec::new();
        for step in 0..400 {
            let answer = planner
                .execute(&request(step, tool))
                .unwrap_or_else(|e| panic!("{e}"));
            for c in &answer.commands {
                match c {
                    Command::Gripper(g) => {
                        if g.action == GripperAction::Close {
                            at_close = Some(tool);
                        }
                        kinds.push(format!("{:?}", g.action));
                    }
                    Command::EndEffectorDeltas(d) => {
                        integrate(&mut tool, &d.actions);
                        tool.position[2] = tool.position[2].max(floor_z);
                        if kinds.last().is_none_or(|k| k != "deltas") {
                            kinds.push("deltas".into());
                        }
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
            if answer.done {
                return (kinds, answer, at_close);
            }
        }
        panic!("no done in 400 calls: {kinds:?}");
    }

    #[test]
    fn with_the_finger_span_the_fingers_open_to_the_grasp_until_the_close() {
        let cfg = CartesianConfig {
            finger_span_m: Some(0.08),
            ..widowx()
        };
        let mut planner = CartesianPlanner::new(cfg);
        let mut tool = Pose {
            position: [0.2, 0.0, 0.2],
            orientation_xyzw: DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2).to_array(),
        };
        // (gripper command's opening, or the rows' gripper column) in order.
        let mut openings = Vec::new();
        for step in 0..400 {
            let answer = planner.execute(&request(step, tool)).unwrap();
            for c in &answer.commands {
                match c {
                    Command::Gripper(g) => openings.push((format!("{:?}", g.action), g.opening_m)),
                    Command::EndEffectorDeltas(d) => {
                        integrate(&mut tool, &d.actions);
                        let column = d.actions[0][6];
                        if openings
                            .last()
                            .is_none_or(|(k, o)| k != "rows" || *o != Some(column))
                        {
                            openings.push(("rows".into(), Some(column)));
                        }
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
            if answer.done {
                assert!(answer.failure.is_none(), "{:?}", answer.failure);
                break;
            }
        }
        // The grasp opens 5 cm of the 8: 0.625 of the span until the close,
        // then closed while carrying, fully open after the release.
        assert_eq!(
            openings,
            [
                ("Open".to_string(), Some(0.05)),
                ("rows".into(), Some(0.625)),
                ("Close".into(), None),
                ("rows".into(), Some(0.0)),
                ("Open".into(), None),
                ("rows".into(), Some(1.0)),
            ],
            "{openings:?}"
        );
        let bad = serde_json::json!({"approach_axis": [1, 0, 0], "closing_axis": [0, 1, 0], "finger_span_m": 0});
        let message = CartesianConfig::from_json(&bad).unwrap_err().to_string();
        assert!(message.contains("finger_span_m"), "{message}");
    }

    #[test]
    fn a_move_that_only_turns_is_not_taken_for_stopped() {
        // The tool starts where the approach goes, a quarter turn off the
        // grasp's yaw (0): the approach is all turn and must still finish it.
        let start = Pose {
            position: [0.30, 0.05, 0.02 + 0.08],
            orientation_xyzw: (DQuat::from_rotation_z(1.2)
                * DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2))
            .to_array(),
        };
        let (_, last, at_close) = run_from(start, f64::NEG_INFINITY);
        assert!(last.failure.is_none(), "{:?}", last.failure);
        let q = DQuat::from_array(
            at_close
                .unwrap_or_else(|| panic!("no close"))
                .orientation_xyzw,
        );
        let grasp = DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2);
        assert!(q.angle_between(grasp) <= widowx().turn_tolerance_rad, "{q}");
    }

    #[test]
    fn a_pick_and_place_opens_moves_closes_carries_and_releases() {
        let (kinds, last) = run(f64::NEG_INFINITY);
        assert_eq!(
            kinds,
            ["Open", "deltas", "Close", "deltas", "Open", "deltas"],
            "{kinds:?}"
        );
        assert!(last.failure.is_none(), "{:?}", last.failure);
    }

    #[test]
    fn a_move_that_stops_short_settles_nearby_and_fails_further_away() {
        // Grasp at z = 0.02: a floor 1 cm higher is within the 2 cm settle
        // tolerance, one 5 cm higher is not.
        let (kinds, last) = run(0.03);
        assert!(last.failure.is_none(), "{:?} {kinds:?}", last.failure);
        let (_, last) = run(0.07);
        let failure = last
            .failure
            .unwrap_or_else(|| panic!("a 5 cm shortfall succeeded"));
        assert_eq!(failure.stage, FailureStage::Grasp);
        assert!(
            failure.reason.contains("descend stopped"),
            "{}",
            failure.reason
        );
    }

    #[test]
    fn a_world_without_the_tool_pose_is_refused() {
        let mut planner = CartesianPlanner::new(widowx());
        let mut r = request(
            0,
            Pose {
                position: [0.0; 3],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
        );
        r.robot.end_effector = None;
        let e = planner.execute(&r).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("end_effector"), "{e}");
    }
}
