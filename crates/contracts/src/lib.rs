//! Typed interfaces of Pointing-VLA.
//!
//! - [`kinds`]: the geometry kinds heads emit and slots consume, and how a
//!   slot reads a head ([`kinds::readout`]).
//! - [`heads`]: head kinds (`pointing`, `ofg`, `vtg`, `attention`, `text`)
//!   and the geometry each emits.
//! - [`template`]: query templates such as `"pick up the {source}"`.
//! - [`pipeline`]: the pipeline TOML file, loaded and validated into a
//!   [`Pipeline`]; [`camera`] is its `[camera]` section.
//! - [`source`]: where each value of a pipeline file came from, for errors
//!   that name `file:line:column`.
//! - [`execution`]: the plain data that crosses an executor boundary (in
//!   process, through the C ABI as JSON, or over a transport): slot targets in
//!   the robot frame, robot state, scene, observations and outcomes.

pub mod camera;
mod document;
pub mod error;
pub mod execution;
pub mod heads;
pub mod kinds;
pub mod pipeline;
mod reader;
pub mod source;
pub mod template;

pub use error::{ContractsError, PipelineDiagnostic};
pub use execution::{
    CameraModel, ConsumedSlot, DepthImage, EXECUTION_SCHEMA_VERSION, EpisodeSpec, EpisodeStart,
    ExecuteOutcome, ExecuteRequest, ExecutionTimings, ExecutorDescription, Failure, FailureStage,
    Heatmap, JointTrajectory, Observation, RgbImage, RobotState, Scene, SceneBox, SlotTarget,
};
pub use heads::{Head, HeadKind, HeadSpec, TextOutput};
pub use kinds::{GeometryKind, Readout, TargetGeometry};
pub use pipeline::{
    Backbone, Contract, ExecutorConfig, ExecutorSource, Pipeline, RunConfig, Slot, Transport,
};
pub use source::{Located, Location, SourceFile};
pub use template::{QueryTemplate, QueryValues};
