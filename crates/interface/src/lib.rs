//! The plain data that crosses the world and executor boundaries.
//!
//! A *world* (the WidowX simulator, a robot, LIBERO) gives observations and
//! takes commands; an *executor* (a planner or an action policy) turns slot
//! targets into commands. Both are reached in process, through a C ABI (as
//! UTF-8 JSON of these types) or over a transport (as its versioned messages),
//! so this crate holds only data and its checks: no TOML front-end, no
//! transport, no learned code. Every crate that implements or hosts a world
//! or an executor depends on it and on nothing heavier.
//!
//! - [`kinds`]: the geometry kind a head emits ([`GeometryKind`]).
//! - [`execution`]: observations, slot targets, grasps, collision worlds,
//!   the executor's request / step / outcome, its description.
//! - [`command`]: what executors send to a world (timed joint trajectories,
//!   gripper commands, end-effector delta chunks, joint-velocity chunks).
//! - [`world`]: what a world says about itself and reports back.
//!
//! Frames: positions are in the robot frame (`base_link`, metres, z up)
//! unless a field says otherwise. Quaternions are unit quaternions in **xyzw**
//! order (field names end in `_xyzw`); a wire format that wants wxyz converts
//! at its own boundary.

pub mod command;
pub mod error;
pub mod execution;
pub mod kinds;
pub mod world;

pub use command::{
    Command, CommandKind, EndEffectorDeltas, GripperAction, GripperCommand, JointVelocities,
};
pub use error::InterfaceError;
pub use execution::{
    CameraModel, CollisionSource, CollisionWorld, ConsumedSlot, DepthImage,
    EXECUTION_SCHEMA_VERSION, EpisodeSpec, ExecuteOutcome, ExecuteRequest, ExecuteStep,
    ExecutionTimings, ExecutorDescription, ExecutorKind, Failure, FailureStage, GraspPose,
    GraspSource, Heatmap, JointTrajectory, MAX_JSON_SAFE_SEED, Observation, Pose, RgbImage,
    RobotState, SceneBox, SegmentPlan, SlotTarget,
};
pub use kinds::GeometryKind;
pub use world::{ApplyReport, Evaluation, WorldDescription};
