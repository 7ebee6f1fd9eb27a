//! Data that crosses an executor boundary.
//!
//! These are plain, serde-serializable values with no behaviour beyond
//! validation, because the same values travel in process (the `Executor`
//! trait), through the C ABI (as UTF-8 JSON), and over Zenoh / LCM (as the
//! transport's versioned messages). Every array is spelled out with its frame
//! and unit in the field name or its doc, so that a third-party plugin written
//! from the JSON alone gets it right.
//!
//! Frames: positions are in the robot frame (`base_link`, metres, z up) unless
//! a field says otherwise. Quaternions are unit quaternions in **xyzw** order
//! (field names end in `_xyzw`); a wire format that wants wxyz converts at its
//! own boundary.

use serde::{Deserialize, Serialize};

use crate::kinds::GeometryKind;

/// Version of the JSON schema of the types in this module. Bumped on any
/// change that an older reader could misread.
pub const EXECUTION_SCHEMA_VERSION: u32 = 1;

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
}

/// The robot's joint state at the time of a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RobotState {
    /// Joint names, in the order of `positions`.
    pub joint_names: Vec<String>,
    /// Joint positions, radians for revolute joints and metres for prismatic ones.
    pub positions: Vec<f64>,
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

/// What the executor must avoid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Scene {
    pub obstacles: Vec<SceneBox>,
}

/// One call to an executor: the targets of every slot of the contract.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecuteRequest {
    /// Targets in slot order (the contract's `order`).
    pub targets: Vec<SlotTarget>,
    pub robot: RobotState,
    pub scene: Scene,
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
    pub planning_s: f64,
    pub execution_s: f64,
}

/// The result of one `execute` call.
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
    /// canonical one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// An 8-bit RGB image, row-major HWC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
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

/// What an executor reports after `reset`: an executor that is also the world
/// (a simulator, a robot with a camera) returns the first observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct EpisodeStart {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation: Option<Observation>,
    /// Obstacles the executor knows of, for planners that take them.
    #[serde(default)]
    pub scene: Scene,
}

/// A slot an executor consumes, and the geometry it needs there.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConsumedSlot {
    pub slot: String,
    /// `point` or `trajectory`: the geometry the executor needs for this slot
    /// (an OFG heatmap reaches a `point` slot as its peak).
    pub kind: GeometryKind,
}

/// What an executor says about itself (`describe`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExecutorDescription {
    pub name: String,
    pub version: String,
    /// The slots it consumes, in execution order.
    pub slots: Vec<ConsumedSlot>,
    /// Free-form capability tags, e.g. `"observation"` for an executor whose
    /// `reset` returns the first observation, `"collision_aware"`.
    #[serde(default)]
    pub capabilities: Vec<String>,
}
