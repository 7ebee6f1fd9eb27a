//! Typed interfaces of Pointing-VLA.
//!
//! - [`kinds`]: the geometry kinds heads emit and slots consume, and how a
//!   slot reads a head ([`kinds::readout`]).
//! - [`heads`]: head kinds (`pointing`, `ofg`, `vtg`, `attention`, `text`)
//!   and the geometry each emits.
//! - [`template`]: query templates such as `"pick up the {source}"`.
//! - [`pipeline`]: the pipeline TOML file, loaded and validated into a
//!   [`Pipeline`], one module per section ([`camera`] is its `[camera]`
//!   section); [`pipeline::schema`] lists every table's keys.
//! - [`source`]: where each value of a pipeline file came from, for errors
//!   that name `file:line:column`.
//!
//! The plain data that crosses world and executor boundaries lives in
//! `pvla-interface` (so that worlds, executors and plugins build without the
//! TOML front-end); it is re-exported here for the pipeline's users.

mod document;
pub mod error;
pub mod heads;
pub mod kinds;
pub mod pipeline;
pub use pipeline::camera;
mod reader;
pub mod source;
pub mod template;

pub use error::{ContractsError, PipelineDiagnostic};
pub use heads::{Head, HeadKind, HeadSpec, TextOutput};
pub use kinds::{GeometryKind, Readout, TargetGeometry};

pub use pipeline::{
    BackboneSection, ComponentSource, Contract, ExecutorConfig, Pipeline, ReleaseOver, RunConfig,
    Slot, SlotLift, TransportSection, WorldConfig,
};
pub use pvla_interface::{
    CameraModel, CollisionSource, CollisionWorld, ConsumedSlot, DepthImage,
    EXECUTION_SCHEMA_VERSION, EpisodeSpec, ExecuteOutcome, ExecuteRequest, ExecuteStep,
    ExecutionTimings, ExecutorDescription, ExecutorKind, Failure, FailureStage, GraspPose,
    GraspSource, Heatmap, JointTrajectory, Observation, Pose, RgbImage, RobotState, SceneBox,
    SegmentPlan, SlotTarget, execution,
};
pub use source::{Located, Location, SourceFile};
pub use template::{QueryTemplate, QueryValues};
