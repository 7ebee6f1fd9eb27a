//! Observations, slot targets, grasps, collision worlds and what an
//! executor is asked and answers.
//!
//! One episode, as the runner drives it: the world's `reset` gives the first
//! [`Observation`]; the pipeline's heads read it into [`SlotTarget`]s (with a
//! [`GraspPose`] from perception on the slots where the executor closes the
//! gripper); the executor is then called with an [`ExecuteRequest`] again and
//! again, each [`ExecuteStep`] it answers carrying [`crate::Command`]s that the
//! world applies, until the executor says `done` (or the world's episode is
//! over); the world's `evaluate` judges the episode, and the runner records
//! an [`ExecuteOutcome`].

use serde::{Deserialize, Serialize};

use crate::command::{Command, CommandKind};
use crate::error::InterfaceError;
use crate::kinds::GeometryKind;

/// Version of the JSON schema of the types in this module. Bumped on any
/// change that an older reader could misread.
pub const EXECUTION_SCHEMA_VERSION: u32 = 2;

/// A dense heatmap of logits, row-major, `data.len() == height * width`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heatmap {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// One slot's target, lifted to the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotTarget {
    /// Slot name from the contract, e.g. `"pick"` or `"place"`.
    pub slot: String,
    /// Name of the head that produced the target (the pipeline's `[heads.<name>]`).
    pub head: String,
    /// Geometry kind the head emitted (an OFG heatmap stays `heatmap` here even
    /// though the slot consumes its peak).
    pub kind: GeometryKind,
    /// Target position in the robot frame, metres.
    pub position: [f64; 3],
    /// Optional target orientation in the robot frame, unit quaternion xyzw.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_xyzw: Option<[f64; 4]>,
    /// The normalized image point (x, y) in [0,1]^2 the position was lifted from.
    pub image_point: [f64; 2],
    /// The OFG heatmap, when the head emitted one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heatmap: Option<Heatmap>,
    /// Normalized image waypoints, when the head emitted a trajectory.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// The grasp computed for this slot, present on the slots the executor
    /// describes with `grasp = true` (see [`ConsumedSlot::grasp`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<GraspPose>,
}

impl SlotTarget {
    /// A point target of `slot` from head `head`: the robot-frame `position`
    /// lifted from `image_point`, no orientation, heatmap, trajectory or
    /// grasp (set them with struct update syntax where there are some).
    pub fn point(slot: &str, head: &str, position: [f64; 3], image_point: [f64; 2]) -> SlotTarget {
        SlotTarget {
            slot: slot.into(),
            head: head.into(),
            kind: GeometryKind::Point,
            position,
            orientation_xyzw: None,
            image_point,
            heatmap: None,
            trajectory: None,
            grasp: None,
        }
    }
}

/// Where a [`GraspPose`] came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspSource {
    /// Computed from the depth image, the camera and the slot's target
    /// (`pvla_geometry::grasp`): what a robot can do.
    Perception,
    /// Read from the simulator's object state: a debugging aid a world may
    /// offer (`grasp_hint = "simulator"`), never a reported figure.
    Simulator,
}

impl GraspSource {
    pub fn as_str(self) -> &'static str {
        match self {
            GraspSource::Perception => "perception",
            GraspSource::Simulator => "simulator",
        }
    }
}

/// A parallel-jaw grasp in the robot frame, for a top-down gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspPose {
    /// The pinch point: between the jaws, at the height to close at, metres.
    pub position: [f64; 3],
    /// Unit horizontal axis along which the jaws close.
    pub closing_axis: [f64; 3],
    /// Gripper yaw about z, radians, in (-pi/2, pi/2]: the closing axis is
    /// (-sin yaw, cos yaw, 0). A parallel gripper is symmetric, so yaw and
    /// yaw + pi are the same grasp.
    pub yaw: f64,
    /// The object's width across the jaws, metres.
    pub object_width_m: f64,
    /// How far to open the jaws before closing, metres (width plus margin).
    pub opening_m: f64,
    /// Height of the surface the object rests on, metres.
    pub support_z: f64,
    /// Height of the object's top near the pinch point, metres.
    pub surface_z: f64,
    pub source: GraspSource,
    /// The held object's footprint centre (x, y), metres, when the
    /// pipeline places objects by their centre (`[grasp] place =
    /// "centre"`): the release then puts this point, not the pinch, over
    /// the PLACE point (a bowl held by its rim lands centred, not a radius
    /// off). `None`: the pinch goes over the PLACE point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_centre: Option<[f64; 2]>,
}

/// A pose in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Metres.
    pub position: [f64; 3],
    /// Unit quaternion, xyzw.
    pub orientation_xyzw: [f64; 4],
}

/// The robot's joint state at the time of a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RobotState {
    /// Joint names, in the order of `positions`.
    pub joint_names: Vec<String>,
    /// Joint positions, radians for revolute joints and metres for prismatic ones.
    pub positions: Vec<f64>,
    /// The tool frame's pose (for a WidowX, `ee_gripper_link`), when the
    /// world reports it: what end-effector-delta executors act on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_effector: Option<Pose>,
}

/// An oriented box obstacle in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneBox {
    pub name: String,
    /// Box centre, robot frame, metres.
    pub center: [f64; 3],
    /// Half extents along the box's own axes, metres.
    pub half_extents: [f64; 3],
    /// Box orientation, unit quaternion xyzw.
    pub orientation_xyzw: [f64; 4],
}

/// Where the obstacles of a [`CollisionWorld`] came from. The pipeline
/// names it (`[executor] collision`); `pvla run` prints and records it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionSource {
    /// The simulator's object boxes, as SimplerEnv + cuRobo setups pass
    /// them: for collision avoidance only.
    Simulator,
    /// Built from the depth image (`pvla_geometry::obstacles`): what a robot has.
    Depth,
    /// No obstacles.
    None,
}

impl CollisionSource {
    pub fn as_str(self) -> &'static str {
        match self {
            CollisionSource::Simulator => "simulator",
            CollisionSource::Depth => "depth",
            CollisionSource::None => "none",
        }
    }
}

impl std::fmt::Display for CollisionSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the executor must avoid, and where that knowledge came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollisionWorld {
    pub source: CollisionSource,
    pub obstacles: Vec<SceneBox>,
}

impl CollisionWorld {
    /// No obstacles.
    pub fn empty() -> CollisionWorld {
        CollisionWorld {
            source: CollisionSource::None,
            obstacles: Vec::new(),
        }
    }
}

/// One call to an executor within an episode. The runner calls `execute`
/// with `step` 0, 1, 2, ... and applies the commands of each answer to the
/// world before the next call, until an answer is `done`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecuteRequest {
    /// 0 on the first call of an episode, then one more per call.
    pub step: u32,
    /// Targets in slot order (the contract's `order`); the same on every
    /// call of an episode.
    pub targets: Vec<SlotTarget>,
    /// The robot's state now (after the previous answer's commands).
    pub robot: RobotState,
    /// What the robot sees: always on step 0; on later steps for an
    /// executor that describes `observe_every_step` (a policy), or after an
    /// answer that asked for it (`ExecuteStep::observe_next`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation: Option<Observation>,
    /// The obstacles to avoid (the same on every call of an episode).
    pub collision: CollisionWorld,
}

/// An executor's answer to one [`ExecuteRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecuteStep {
    /// Commands for the world, applied in order before the next call.
    #[serde(default)]
    pub commands: Vec<Command>,
    /// No further call is wanted this episode (after these commands).
    pub done: bool,
    /// Why the executor gave up (a planning failure, say); only with `done`.
    /// The world's evaluation still judges the episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<Failure>,
    /// Time the executor spent on this call (planning, policy inference).
    #[serde(default)]
    pub timings: ExecutionTimings,
    /// What the motion planner said for each segment planned in this call,
    /// in order (a planner executor's; empty for a policy).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<SegmentPlan>,
    /// The next request is to carry an observation taken after these
    /// commands: a planner that looks again at one moment of the episode
    /// (the object just lifted) without the cost of an observation at
    /// every call. Absent is false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub observe_next: bool,
}

impl ExecuteStep {
    /// `commands` to apply before the next call, which is wanted.
    pub fn proceed(commands: Vec<Command>) -> ExecuteStep {
        ExecuteStep {
            commands,
            done: false,
            failure: None,
            timings: ExecutionTimings::default(),
            plans: Vec::new(),
            observe_next: false,
        }
    }

    /// The episode's last answer: `commands` (possibly none), then no more
    /// calls, no failure.
    pub fn finish(commands: Vec<Command>) -> ExecuteStep {
        ExecuteStep {
            done: true,
            ..ExecuteStep::proceed(commands)
        }
    }

    /// The executor gives up: no commands, no more calls, `failure`.
    pub fn give_up(failure: Failure) -> ExecuteStep {
        ExecuteStep {
            failure: Some(failure),
            ..ExecuteStep::finish(Vec::new())
        }
    }

    /// One command to apply and a call after it, or the failure that ends
    /// the episode: what a closed-loop executor answers each call.
    pub fn next(command: Result<Command, Failure>) -> ExecuteStep {
        match command {
            Ok(command) => ExecuteStep::proceed(vec![command]),
            Err(failure) => ExecuteStep::give_up(failure),
        }
    }

    /// With the time this call spent.
    pub fn timed(self, timings: ExecutionTimings) -> ExecuteStep {
        ExecuteStep { timings, ..self }
    }

    /// With what the motion planner said in this call.
    pub fn planned(self, plans: Vec<SegmentPlan>) -> ExecuteStep {
        ExecuteStep { plans, ..self }
    }
}

/// What a planner executor's motion planner said for one segment of the
/// pick-and-place (`approach`, `descend`, `lift`, ...): the planner's status
/// (cuRobo's vocabulary, e.g. `"Success"`, `"IK Fail"`, or `"planner
/// unreachable"` when it did not answer) and its solve time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentPlan {
    pub segment: String,
    pub status: String,
    /// Seconds the planner reported for the call (0 when it did not answer).
    pub solve_time_s: f64,
}

impl SegmentPlan {
    /// The status of a segment the planner solved.
    pub const SUCCESS: &str = "Success";

    pub fn success(&self) -> bool {
        self.status == SegmentPlan::SUCCESS
    }
}

/// Which stage of a pick-and-place failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureStage {
    Grasp,
    Transfer,
    Place,
    Planning,
    Other,
}

impl FailureStage {
    pub const ALL: [FailureStage; 5] = [
        FailureStage::Grasp,
        FailureStage::Transfer,
        FailureStage::Place,
        FailureStage::Planning,
        FailureStage::Other,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            FailureStage::Grasp => "grasp",
            FailureStage::Transfer => "transfer",
            FailureStage::Place => "place",
            FailureStage::Planning => "planning",
            FailureStage::Other => "other",
        }
    }
}

impl std::fmt::Display for FailureStage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why an execution failed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failure {
    pub stage: FailureStage,
    /// Human-readable reason, e.g. `"executor unreachable"` or `"IK Fail"`.
    pub reason: String,
}

/// A joint-space trajectory sampled at a fixed interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct JointTrajectory {
    pub joint_names: Vec<String>,
    /// Seconds between consecutive rows of `positions`.
    pub dt: f64,
    /// One row per time step, each row in `joint_names` order.
    pub positions: Vec<Vec<f64>>,
}

/// Wall-clock seconds spent per phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ExecutionTimings {
    /// Deciding what to do: planning, policy inference.
    pub planning_s: f64,
    /// Carrying it out: the world applying commands.
    pub execution_s: f64,
}

impl ExecutionTimings {
    /// An executor's call: `planning_s` deciding, nothing carried out yet.
    pub fn planning(planning_s: f64) -> ExecutionTimings {
        ExecutionTimings {
            planning_s,
            execution_s: 0.0,
        }
    }
}

/// How one episode's execution ended: the world's judgement, the executor's
/// failure if it gave up, the executed joint trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecuteOutcome {
    pub success: bool,
    /// Present exactly when `success` is false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<Failure>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<JointTrajectory>,
    #[serde(default)]
    pub timings: ExecutionTimings,
}

/// Which episode to set up on `reset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    /// Task key, e.g. `"spoon_on_towel"`.
    pub task: String,
    /// Index of a canonical layout of the task (0..24 for the Bridge tasks).
    pub episode: u32,
    /// When set, the layout is drawn at random from this seed instead of the
    /// canonical one. A world accepts any `u64`; the seeds this project draws
    /// and records are at most [`MAX_JSON_SAFE_SEED`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// The largest seed the runner draws, records or accepts as a run seed:
/// 2^53 - 1, the largest integer an IEEE double holds exactly, so JSON readers
/// that parse every number as a double (JavaScript, `jq`) read episode records
/// and summaries without rounding a seed into another layout's.
pub const MAX_JSON_SAFE_SEED: u64 = (1 << 53) - 1;

/// An 8-bit RGB image, row-major HWC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Check that the buffer holds `width * height * 3` bytes.
    pub fn validate(&self) -> Result<(), InterfaceError> {
        let want = self.width as usize * self.height as usize * 3;
        if self.width == 0 || self.height == 0 || self.data.len() != want {
            return Err(InterfaceError::Image(format!(
                "{}x{} RGB image needs {want} bytes, has {}",
                self.width,
                self.height,
                self.data.len()
            )));
        }
        Ok(())
    }

    /// Area-resample to `width` x `height`: each output pixel is the mean of
    /// the source area it covers (fractional coverage at the edges).
    ///
    /// This is the one resize between a camera image and a backbone's input
    /// size, used both where training images are made and where a pipeline
    /// feeds an observation to a backbone, so the two see the same pixels.
    pub fn resized_area(&self, width: u32, height: u32) -> Result<RgbImage, InterfaceError> {
        self.validate()?;
        if width == 0 || height == 0 {
            return Err(InterfaceError::Image(format!(
                "cannot resize a {}x{} image to {width}x{height}",
                self.width, self.height
            )));
        }
        if (width, height) == (self.width, self.height) {
            return Ok(self.clone());
        }
        let (sw, sh) = (self.width as usize, self.height as usize);
        let (dw, dh) = (width as usize, height as usize);
        let cols = area_weights(sw, dw);
        let rows = area_weights(sh, dh);
        // Horizontal pass into f32 rows, then vertical.
        let mut horizontal = vec![0f32; sh * dw * 3];
        for y in 0..sh {
            let src = &self.data[y * sw * 3..(y + 1) * sw * 3];
            for (x, taps) in cols.iter().enumerate() {
                let mut acc = [0f32; 3];
                for &(i, w) in taps {
                    for c in 0..3 {
                        acc[c] += w * f32::from(src[i * 3 + c]);
                    }
                }
                horizontal[(y * dw + x) * 3..(y * dw + x) * 3 + 3].copy_from_slice(&acc);
            }
        }
        let mut data = vec![0u8; dh * dw * 3];
        for (y, taps) in rows.iter().enumerate() {
            for x in 0..dw {
                let mut acc = [0f32; 3];
                for &(i, w) in taps {
                    for c in 0..3 {
                        acc[c] += w * horizontal[(i * dw + x) * 3 + c];
                    }
                }
                for c in 0..3 {
                    data[(y * dw + x) * 3 + c] = acc[c].round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }
}

/// For each of `dst` output cells, the source indices it covers and their
/// normalised coverage weights.
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (a, b) = (o as f64 * scale, (o + 1) as f64 * scale);
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).min(src);
            (first..last)
                .filter_map(|i| {
                    let cover = (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
                    (cover > 1e-9).then_some((i, (cover / scale) as f32))
                })
                .collect()
        })
        .collect()
}

/// A depth image in metres, row-major; 0 or non-finite means no reading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// Pinhole intrinsics plus the camera's pose in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Translation of T_r<-c (camera origin in the robot frame), metres.
    pub robot_from_camera_translation: [f64; 3],
    /// Rotation of T_r<-c (OpenCV camera axes to robot axes), unit quaternion xyzw.
    pub robot_from_camera_rotation_xyzw: [f64; 4],
}

impl CameraModel {
    /// A `width` x `height` pinhole camera with focal lengths `focal_px`
    /// (fx, fy) and principal point `principal_px` (cx, cy), in pixels, at
    /// `robot_from_camera` (translation, rotation xyzw) in the robot frame.
    pub fn pinhole(
        (width, height): (u32, u32),
        [fx, fy]: [f64; 2],
        [cx, cy]: [f64; 2],
        (translation, rotation_xyzw): ([f64; 3], [f64; 4]),
    ) -> CameraModel {
        CameraModel {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            robot_from_camera_translation: translation,
            robot_from_camera_rotation_xyzw: rotation_xyzw,
        }
    }
}

/// What the robot sees at the start of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub rgb: RgbImage,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<DepthImage>,
    pub camera: CameraModel,
    pub robot: RobotState,
    /// The task instruction, e.g. `"put the spoon on the towel"`.
    pub instruction: String,
    /// Task fields a query template may use (`source`, `goal`, ...).
    #[serde(default)]
    pub fields: std::collections::BTreeMap<String, String>,
}

/// A slot an executor consumes, and the geometry it needs there.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConsumedSlot {
    pub slot: String,
    /// `point` or `trajectory`: the geometry the executor needs for this slot
    /// (an OFG heatmap reaches a `point` slot as its peak).
    pub kind: GeometryKind,
    /// The executor closes the gripper on this slot's target and wants a
    /// [`GraspPose`] with it, computed by the runner from perception.
    #[serde(default)]
    pub grasp: bool,
}

impl ConsumedSlot {
    /// A slot whose target the executor reads as a point; `grasp`: it closes
    /// the gripper there and wants the grasp pose with it.
    pub fn point(slot: &str, grasp: bool) -> ConsumedSlot {
        ConsumedSlot {
            slot: slot.into(),
            kind: GeometryKind::Point,
            grasp,
        }
    }
}

/// The two kinds of executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExecutorKind {
    /// Slot targets -> poses -> collision-aware segments -> joint
    /// trajectories (the built-in `pvla-motion` planner, the cuRobo bridge).
    Planner,
    /// Closed loop: observation (+ typed guidance) -> action chunk, until the
    /// policy or a step budget ends the episode (pi0.5, NORA-1.5).
    Policy,
}

impl ExecutorKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ExecutorKind::Planner => "planner",
            ExecutorKind::Policy => "policy",
        }
    }
}

/// What an executor says about itself (`describe`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecutorDescription {
    pub name: String,
    pub version: String,
    pub kind: ExecutorKind,
    /// The slots it consumes, in execution order.
    pub slots: Vec<ConsumedSlot>,
    /// The commands it sends; the world must accept every one.
    pub commands: Vec<CommandKind>,
    /// Whether every request (not only the first of an episode) must carry
    /// the observation: true for a closed-loop policy.
    #[serde(default)]
    pub observe_every_step: bool,
    /// Free-form capability tags, e.g. `"collision_aware"`.
    #[serde(default)]
    pub capabilities: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: u32, height: u32, f: impl Fn(u32, u32, u32) -> u8) -> RgbImage {
        let mut data = Vec::new();
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    data.push(f(x, y, c));
                }
            }
        }
        RgbImage {
            width,
            height,
            data,
        }
    }

    #[test]
    fn integer_factor_resize_is_the_block_mean() {
        let src = image(10, 6, |x, y, c| (x * 20 + y * 7 + c * 3) as u8);
        let out = src.resized_area(5, 3).unwrap();
        for y in 0..3 {
            for x in 0..5 {
                for c in 0..3 {
                    let mut sum = 0.0;
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let i = (((2 * y + dy) * 10 + 2 * x + dx) * 3 + c) as usize;
                        sum += f64::from(src.data[i]);
                    }
                    let got = out.data[((y * 5 + x) * 3 + c) as usize];
                    assert_eq!(
                        f64::from(got),
                        (sum / 4.0).round(),
                        "pixel ({x}, {y}) channel {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn fractional_resize_keeps_constants_and_the_mean() {
        let flat = image(640, 480, |_, _, c| [40, 120, 200][c as usize]);
        let out = flat.resized_area(123, 77).unwrap();
        assert!(out.data.chunks(3).all(|p| p == [40, 120, 200]));
        let ramp = image(640, 480, |x, _, _| (x * 255 / 639) as u8);
        let small = ramp.resized_area(128, 96).unwrap();
        let mean = |im: &RgbImage| {
            im.data.iter().map(|&v| f64::from(v)).sum::<f64>() / im.data.len() as f64
        };
        assert!((mean(&ramp) - mean(&small)).abs() < 0.5);
        // Monotone along x.
        let row: Vec<u8> = small.data.chunks(3).take(128).map(|p| p[0]).collect();
        assert!(row.windows(2).all(|w| w[0] <= w[1]), "{row:?}");
    }

    #[test]
    fn bad_buffers_and_sizes_are_errors() {
        let bad = RgbImage {
            width: 4,
            height: 4,
            data: vec![0; 47],
        };
        let e = bad.resized_area(2, 2).unwrap_err().to_string();
        assert!(
            e.contains("4x4") && e.contains("48") && e.contains("47"),
            "{e}"
        );
        let good = image(4, 4, |_, _, _| 1);
        let e = good.resized_area(0, 2).unwrap_err().to_string();
        assert!(e.contains("0x2"), "{e}");
    }
}
