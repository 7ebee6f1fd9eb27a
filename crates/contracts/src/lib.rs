//! Typed interfaces of Pointing-VLA.
//!
//! - [`kinds`]: the geometry kinds heads emit and slots consume.
//! - [`execution`]: the plain data that crosses an executor boundary (in
//!   process, through the C ABI as JSON, or over a transport): slot targets in
//!   the robot frame, robot state, scene, observations and outcomes.

pub mod execution;
pub mod kinds;

pub use execution::{
    CameraModel, ConsumedSlot, DepthImage, EXECUTION_SCHEMA_VERSION, EpisodeSpec, EpisodeStart,
    ExecuteOutcome, ExecuteRequest, ExecutionTimings, ExecutorDescription, Failure, FailureStage,
    Heatmap, JointTrajectory, Observation, RgbImage, RobotState, Scene, SceneBox, SlotTarget,
};
pub use kinds::GeometryKind;
