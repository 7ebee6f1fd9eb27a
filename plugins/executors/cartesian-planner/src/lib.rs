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
//! [`PickPlaceTargets`] (`pvla_pick_place`), so both planners put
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
//! With `held_object_radius_m` set, the held object is measured again once
//! it is lifted (`pvla_geometry::held_object_centre`: the points within that
//! radius of the tool that came nearer the camera since the episode's first
//! observation, less the fingers and the hand), and that centre, not the
//! one the grasp measured on the table, goes over the PLACE point: a depth
//! segment on the table cannot tell an object from one it touches (a bowl
//! leaning on a ramekin), nor see a grasp that shifted the object. The
//! executor asks for an observation after the rows that end the lift
//! (`ExecuteStep::observe_next`; not at every call: a LIBERO render costs
//! 0.1 s), and the world must give depth. It applies only where the grasp carries an `object_centre`
//! (`[grasp] release_over = "object_centre"`); a held object not seen (fewer
//! than 10 points) keeps the grasp's. The step is reported as a `measure
//! held` segment, `Success` or `Not Seen`.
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

use glam::{DMat3, DQuat, DVec2, DVec3, EulerRot};
use pvla_execution::{BuiltinExecutor, ExecutionError, Executor, FromConfig};
use pvla_geometry::{DepthView, HeldOptions, HeldRegion, PosedCamera, held_object_centre};
use pvla_interface::{
    Command, CommandKind, ConsumedSlot, DepthImage, EndEffectorDeltas, EpisodeSpec, ExecuteRequest,
    ExecuteStep, ExecutionTimings, ExecutorDescription, ExecutorKind, Failure, FailureStage,
    GripperCommand, Observation, Pose, SegmentPlan,
};
use pvla_pick_place::{PickPlaceTargets, Segment};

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
    /// How far from the tool (xy) a held object may reach, metres
    /// (`held_object_radius_m`). When set, the object is measured again
    /// after the lift (module docs); unset (the default), the grasp's
    /// centre is used.
    pub held_object_radius_m: Option<f64>,
}

impl CartesianConfig {
    /// The keys [`CartesianConfig::from_json`] reads.
    pub const KEYS: [&str; 16] = [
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
        "held_object_radius_m",
    ];

    /// A configuration for a robot with these tool axes and the defaults
    /// for everything else (the start tilt kept, 8 cm approach, 10 cm lift, 10 cm/s, 5 cm/s
    /// carrying, 1 rad/s,
    /// 20 Hz, 10 rows a call, 5 mm and 0.05 rad, settled within 2 cm, 60
    /// calls a move).
    pub fn for_tool(
        approach_axis: DVec3,
        closing_axis: DVec3,
    ) -> Result<CartesianConfig, ExecutionError> {
        let unit = |v: DVec3, key: &str| {
            let n = v.length();
            if v.is_finite() && n > 1e-9 {
                Ok(v / n)
            } else {
                Err(ExecutionError::InvalidConfig(format!(
                    "{NAME} config `{key}` must be a non-zero finite vector, got {v}"
                )))
            }
        };
        let (a, c) = (
            unit(approach_axis, "approach_axis")?,
            unit(closing_axis, "closing_axis")?,
        );
        if a.dot(c).abs() > 1e-3 {
            return Err(ExecutionError::InvalidConfig(format!(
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
            held_object_radius_m: None,
        })
    }

    /// Parse the config table: `approach_axis` and `closing_axis` are
    /// required (they depend on the robot), the rest optional; unknown keys
    /// are refused.
    pub fn from_json(config: &serde_json::Value) -> Result<CartesianConfig, ExecutionError> {
        let table = config.as_object().ok_or_else(|| {
            ExecutionError::InvalidConfig(format!(
                "{NAME} config must be a table with `approach_axis` and `closing_axis`, got {config}"
            ))
        })?;
        let axis = |key: &str| -> Result<DVec3, ExecutionError> {
            let value = table.get(key).ok_or_else(|| {
                ExecutionError::InvalidConfig(format!(
                    "{NAME} config needs `{key}`, a tool-frame axis of the robot \
                     (WidowX 250s: approach_axis = [1, 0, 0], closing_axis = [0, 1, 0]; \
                     LIBERO's Panda: [0, 0, 1] and [0, 1, 0])"
                ))
            })?;
            serde_json::from_value::<[f64; 3]>(value.clone())
                .map(DVec3::from_array)
                .map_err(|_| {
                    ExecutionError::InvalidConfig(format!(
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
                        ExecutionError::InvalidConfig(format!(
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
                            return Err(ExecutionError::InvalidConfig(format!(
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
                "held_object_radius_m" => out.held_object_radius_m.insert(0.0),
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
                    return Err(ExecutionError::InvalidConfig(format!(
                        "unknown key `{key}` in {NAME} config (known: {})",
                        CartesianConfig::KEYS.join(", ")
                    )));
                }
            };
            *number = value
                .as_f64()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    ExecutionError::InvalidConfig(format!(
                        "{NAME} config `{key}` must be a positive number, got {value}"
                    ))
                })?;
        }
        if out.settle_tolerance_m < out.tolerance_m {
            return Err(ExecutionError::InvalidConfig(format!(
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

/// This planner starts with the jaws open to the grasp: every segment.
const ORDER: [Segment; 9] = Segment::ALL;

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
    /// The episode's first depth image, while the held object is still to
    /// be measured (`held_object_radius_m` set and the grasp's centre
    /// released over the PLACE point); taken when it is.
    first_depth: Option<DepthImage>,
    /// The rows last sent end at the move's goal (the tool should be there
    /// at the next call).
    rows_reach_goal: bool,
}

impl Episode {
    /// Whether the next call is to carry an observation: the held object is
    /// still to be measured and the rows just sent end the lift (the
    /// measurement is made at the call that finds it done; a lagging
    /// controller asks again).
    fn wants_observation(&self) -> bool {
        self.first_depth.is_some()
            && match ORDER.get(self.next) {
                Some(Segment::Lift) => self.rows_reach_goal,
                Some(Segment::Transfer) => true,
                _ => false,
            }
    }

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

/// The `measure held` step: the held object's centre from the first depth
/// image `before` and `observation` (the object lifted), and `place` moved
/// so that centre lands on the PLACE point; the step's status.
fn measure_held(
    targets: &mut PickPlaceTargets,
    before: &DepthImage,
    observation: Option<&Observation>,
    tool: &Pose,
    radius_m: f64,
) -> Result<&'static str, String> {
    let observation = observation.ok_or("the world gave no observation after the lift")?;
    let now = observation
        .depth
        .as_ref()
        .ok_or("the observation after the lift has no depth image")?;
    fn view(d: &DepthImage) -> Result<DepthView<'_>, String> {
        DepthView::metres(d.width, d.height, &d.data).map_err(|e| format!("depth image: {e}"))
    }
    let camera = PosedCamera::from_model(&observation.camera)
        .and_then(|c| c.rescaled(now.width, now.height))
        .map_err(|e| format!("the observation's camera: {e}"))?;
    let tool_at = DVec3::from_array(tool.position);
    let region = HeldRegion {
        tool: tool_at,
        closing_axis: DVec2::new(-targets.yaw.sin(), targets.yaw.cos()),
        opening_m: targets.opening_m,
        radius_m,
        // Half the lift above the support: what stood on it stays below.
        floor_z: targets.support_z + 0.5 * (tool_at.z - targets.grasp_z).max(0.0),
    };
    let held = held_object_centre(
        &view(before)?,
        &view(now)?,
        &camera,
        &region,
        &HeldOptions::default(),
    )
    .map_err(|e| e.to_string())?;
    Ok(match held {
        Some(held) => {
            let offset = tool_at.truncate() - held.centre;
            let place = targets.place_point.truncate() + offset;
            targets.place = DVec3::new(place.x, place.y, targets.place.z);
            SegmentPlan::SUCCESS
        }
        None => NOT_SEEN,
    })
}

/// The `measure held` status when too few points were the held object's.
const NOT_SEEN: &str = "Not Seen";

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
        observation: Option<&Observation>,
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
        while let Some(&segment) = ORDER.get(episode.next) {
            // Lifted: the held object, measured again, before the transfer.
            if segment == Segment::Transfer
                && let (Some(radius_m), Some(before)) =
                    (cfg.held_object_radius_m, episode.first_depth.take())
            {
                let status =
                    measure_held(&mut episode.targets, &before, observation, tool, radius_m)
                        .map_err(|why| Failure {
                            stage: FailureStage::Transfer,
                            reason: format!("{NAME}: measure held: {why}"),
                        })?;
                plans.push(SegmentPlan {
                    segment: "measure held".into(),
                    status: status.into(),
                    solve_time_s: 0.0,
                });
            }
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
            let end = actions
                .iter()
                .fold(here, |p, r| p + DVec3::new(r[0], r[1], r[2]));
            episode.rows_reach_goal = end.distance(goal.0) < 1e-9;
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
                ConsumedSlot::point("pick", true),
                ConsumedSlot::point("place", false),
            ],
            commands: vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper],
            observe_every_step: false,
            capabilities: Vec::new(),
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        self.episode = None;
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let started = Instant::now();
        let tool = request.robot.end_effector.ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{NAME} servos on the tool pose, but the robot state carries no `end_effector` \
                 (the world does not report it)"
            ))
        })?;
        if !(tool.position.iter().chain(&tool.orientation_xyzw)).all(|v| v.is_finite()) {
            return Err(ExecutionError::InvalidRequest(format!(
                "{NAME}: the reported tool pose {tool:?} is not finite"
            )));
        }
        if request.step == 0 {
            let targets = PickPlaceTargets::from_request(NAME, request)?;
            let first_depth = match (self.cfg.held_object_radius_m, targets.object_centre) {
                (Some(_), Some(_)) => Some(
                    request
                        .observation
                        .as_ref()
                        .and_then(|o| o.depth.clone())
                        .ok_or_else(|| {
                            ExecutionError::InvalidRequest(format!(
                                "{NAME} config `held_object_radius_m` measures the held object \
                                 on depth images, but step 0's request has no observation with depth"
                            ))
                        })?,
                ),
                _ => None,
            };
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
                first_depth,
                rows_reach_goal: false,
            });
        }
        let mut plans = Vec::new();
        let next = self.next_commands(&tool, request.observation.as_ref(), &mut plans);
        let observe_next = self
            .episode
            .as_ref()
            .is_some_and(Episode::wants_observation);
        let step = match next {
            Ok(Some(command)) => ExecuteStep {
                observe_next,
                ..ExecuteStep::proceed(vec![command])
            },
            Ok(None) => ExecuteStep::finish(Vec::new()),
            Err(failure) => ExecuteStep::give_up(failure),
        };
        let timings = ExecutionTimings::planning(started.elapsed().as_secs_f64());
        Ok(step.timed(timings).planned(plans))
    }
}

impl FromConfig for CartesianPlanner {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        Ok(CartesianPlanner::new(CartesianConfig::from_json(config)?))
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutionError> {
    Ok(Box::new(CartesianPlanner::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });

// The cdylib is a C ABI executor plugin with `--features plugin` (see
// Cargo.toml for why that is not a default).
#[cfg(feature = "plugin")]
pvla_plugin_sdk::export_executor!(CartesianPlanner);

#[cfg(test)]
mod tests {
    use super::*;
    use pvla_interface::{
        CollisionWorld, GraspPose, GraspSource, GripperAction, RobotState, SlotTarget,
    };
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
            grasp,
            ..SlotTarget::point(slot, "test", position, [0.5, 0.5])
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

    /// A camera 1 m over (0.3, 0) looking straight down, 120x120 pixels.
    fn overhead() -> pvla_interface::CameraModel {
        pvla_interface::CameraModel::pinhole(
            (120, 120),
            [120.0, 120.0],
            [59.5, 59.5],
            ([0.3, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),
        )
    }

    /// What [`overhead`] sees of a flat disc (centre, radius, top) over a
    /// table at z = 0.
    fn observe_disc(centre: DVec2, radius: f64, top: f64) -> Observation {
        let camera = overhead();
        let posed = PosedCamera::from_model(&camera).unwrap();
        let mut data = vec![1.0f32; 120 * 120];
        for row in 0..120u32 {
            for col in 0..120u32 {
                let pixel = pvla_geometry::PixelPoint::new(col.into(), row.into()).unwrap();
                let on_top = posed.back_project(pixel, 1.0 - top).unwrap();
                if on_top.truncate().distance(centre) <= radius {
                    data[(row * 120 + col) as usize] = (1.0 - top) as f32;
                }
            }
        }
        Observation {
            rgb: pvla_interface::RgbImage {
                width: 120,
                height: 120,
                data: vec![0; 120 * 120 * 3],
            },
            depth: Some(DepthImage {
                width: 120,
                height: 120,
                data,
            }),
            camera,
            robot: RobotState {
                joint_names: Vec::new(),
                positions: Vec::new(),
                end_effector: None,
            },
            instruction: "put the bowl on the plate".into(),
            fields: Default::default(),
        }
    }

    #[test]
    fn the_held_object_measured_after_the_lift_goes_over_the_place_point() {
        // A bowl of 6 cm radius held by its rim at the grasp's pinch (0.30,
        // 0.05), its centre 5 cm along the closing axis (y); the grasp
        // measured it 3 cm further (a neighbour in its segment).
        let pinch = DVec2::new(0.30, 0.05);
        let bowl = DVec2::new(0.30, 0.10);
        let cfg = CartesianConfig {
            held_object_radius_m: Some(0.14),
            ..widowx()
        };
        let mut planner = CartesianPlanner::new(cfg);
        assert!(!planner.describe().observe_every_step);
        let mut tool = Pose {
            position: [0.2, 0.0, 0.2],
            orientation_xyzw: DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2).to_array(),
        };
        let mut held = false;
        let mut release = None;
        let mut plans = Vec::new();
        // Observations after step 0: only where an answer asked, as `drive` gives them.
        let (mut asked, mut observed) = (false, 0);
        for step in 0..400 {
            let mut req = request(step, tool);
            if let Some(g) = req.targets[0].grasp.as_mut() {
                g.object_centre = Some([0.30, 0.13]);
            }
            // On the table, or carried 5 cm off the tool, its top 1 cm over it.
            let (centre, top) = if held {
                let at = DVec3::from_array(tool.position);
                (at.truncate() + (bowl - pinch), at.z + 0.01)
            } else {
                (bowl, 0.03)
            };
            if step == 0 || asked {
                req.observation = Some(observe_disc(centre, 0.06, top));
                observed += usize::from(step > 0);
            }
            let answer = planner.execute(&req).unwrap_or_else(|e| panic!("{e}"));
            asked = answer.observe_next;
            plans.extend(answer.plans.iter().cloned());
            for c in &answer.commands {
                match c {
                    Command::Gripper(g) if g.action == GripperAction::Close => held = true,
                    Command::Gripper(g) if held && g.action == GripperAction::Open => {
                        held = false;
                        release = Some(tool);
                    }
                    Command::Gripper(_) => {}
                    Command::EndEffectorDeltas(d) => integrate(&mut tool, &d.actions),
                    other => panic!("unexpected {other:?}"),
                }
            }
            if answer.done {
                assert!(answer.failure.is_none(), "{:?}", answer.failure);
                break;
            }
        }
        let measured: Vec<&str> = plans
            .iter()
            .filter(|p| p.segment == "measure held")
            .map(|p| p.status.as_str())
            .collect();
        assert_eq!(measured, [SegmentPlan::SUCCESS]);
        // Asked for when the lift's last rows were sent: one or two, not every call.
        assert!(
            (1..=2).contains(&observed),
            "{observed} observations asked for"
        );
        // The bowl's centre over the PLACE point (0.25, -0.10): the tool
        // 5 cm short of it, not the grasp's 8.
        let at = DVec2::from_array(
            release.unwrap_or_else(|| panic!("never released")).position[..2]
                .try_into()
                .unwrap(),
        );
        let expected = DVec2::new(0.25, -0.10) + (pinch - bowl);
        assert!(
            at.distance(expected) < 0.012,
            "released at {at}, expected {expected}"
        );
        // Without depth at step 0 the setting is refused, naming it.
        let mut planner = CartesianPlanner::new(cfg);
        let mut req = request(0, tool);
        if let Some(g) = req.targets[0].grasp.as_mut() {
            g.object_centre = Some([0.30, 0.13]);
        }
        let e = planner.execute(&req).unwrap_err().to_string();
        assert!(e.contains("held_object_radius_m"), "{e}");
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
