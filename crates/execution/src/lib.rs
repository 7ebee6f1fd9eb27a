//! The execution API: what executors, worlds, their hosts and their
//! plugins all program against.
//!
//! - [`Executor`] and [`World`]: the two traits. Built-in ones register a
//!   [`BuiltinExecutor`] / [`BuiltinWorld`] with `inventory::submit!` and are
//!   found by the name a pipeline gives; plugins (`pvla-plugin-host`) and
//!   remote components (`pvla-remote`) implement the same traits, so the rest
//!   of the system does not care which kind it holds.
//! - [`ExecutionError`]: the one error both report across the boundary.
//! - [`FromConfig`]: construction from a pipeline's `config` table.
//! - [`drive`]: the episode protocol between an executor and a world.
//! - [`validate_request`] / [`validate_outcome`] / ...: the boundary checks
//!   both sides of every boundary run.
//! - [`abi`]: the `#[repr(C)]` types of the C ABIs (headers in `include/`),
//!   shared by the host that loads plugins and the SDK that exports them.
//!
//! This crate depends on `pvla-interface` only: a plugin links it and
//! `pvla-plugin-sdk`, nothing of the host, the transport or conformance.

pub mod abi;
pub mod drive;
mod validate;

use std::path::PathBuf;

use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep,
    ExecutorDescription, GraspPose, Observation, SceneBox, WorldDescription,
};

pub use drive::{DriveLimits, DriveReport, drive};
pub use validate::{
    validate_apply_report, validate_evaluation, validate_grasp, validate_observation,
    validate_outcome, validate_request, validate_scene_boxes, validate_step,
};

/// The key of a plugin's description that names its JSON schema version
/// ([`pvla_interface::EXECUTION_SCHEMA_VERSION`]).
pub const SCHEMA_VERSION_KEY: &str = "schema_version";

/// The capability tag of [`World::collision_boxes`].
pub const COLLISION_BOXES: &str = "collision_boxes";
/// The capability tag of [`World::grasp_hint`].
pub const GRASP_HINT: &str = "grasp_hint";

/// Construction of an executor or world from the pipeline's `config` table,
/// as JSON: what a built-in registration and a plugin export both call.
/// Reject unknown keys and wrong types with [`ExecutionError::InvalidConfig`]
/// naming the key and the value: the conformance suite sends an unknown key
/// and expects an error naming it.
pub trait FromConfig: Sized {
    fn from_config(config: &serde_json::Value) -> Result<Self, ExecutionError>;
}

/// Errors across the execution boundary: an executor or a world refusing a
/// call, or a host failing to reach or load one (in process, as a plugin or
/// remote).
#[derive(Debug, thiserror::Error)]
pub enum ExecutionError {
    /// The executor's `config` table was rejected; the message names the key.
    #[error("invalid executor config: {0}")]
    InvalidConfig(String),
    /// A request the executor cannot act on (non-finite target, missing slot, ...).
    #[error("invalid request: {0}")]
    InvalidRequest(String),
    /// No built-in executor has this name.
    #[error("unknown executor `{name}` (built-ins: {known})")]
    UnknownExecutor { name: String, known: String },
    /// No built-in world has this name.
    #[error("unknown world `{name}` (built-ins: {known})")]
    UnknownWorld { name: String, known: String },
    /// A world was asked for an aid it does not offer.
    #[error("world `{world}` does not offer `{what}`")]
    NotOffered { world: String, what: &'static str },
    /// The executor failed in a way that is not the task's outcome.
    #[error("executor `{executor}` failed: {message}")]
    Internal { executor: String, message: String },
    /// A world that cannot start: what it runs on is not installed, or its
    /// process did not come up; the message says which and what to do.
    #[error("world `{world}` cannot start: {message}")]
    WorldUnavailable { world: String, message: String },
    /// An outcome that contradicts itself (success with a failure, NaN timings, ...).
    #[error("invalid outcome: {0}")]
    InvalidOutcome(String),
    /// The plugin file could not be read or opened as a shared library.
    #[error("cannot load plugin `{path}`: {message}")]
    PluginLoad { path: PathBuf, message: String },
    /// The plugin was built against another version of `pvla_executor.h`.
    #[error(
        "executor plugin `{path}` speaks executor ABI version {plugin}, this host speaks version {host}; rebuild it against pvla_executor.h version {host}"
    )]
    AbiMismatch {
        path: PathBuf,
        plugin: u32,
        host: u32,
    },
    /// The world plugin was built against another version of `pvla_world.h`.
    #[error(
        "world plugin `{path}` speaks world ABI version {plugin}, this host speaks version {host}; rebuild it against pvla_world.h version {host}"
    )]
    WorldAbiMismatch {
        path: PathBuf,
        plugin: u32,
        host: u32,
    },
    /// A plugin's description names another JSON schema version (or none).
    #[error(
        "plugin `{path}` describes itself with JSON schema version {plugin}, this host reads version {host} (the `schema_version` key of `{function}`)"
    )]
    SchemaMismatch {
        path: PathBuf,
        function: &'static str,
        /// What the plugin sent, as text (`none` when the key is absent).
        plugin: String,
        host: u32,
    },
    /// A required export is absent.
    #[error("plugin `{path}` does not export `{symbol}` ({message})")]
    MissingSymbol {
        path: PathBuf,
        symbol: String,
        message: String,
    },
    /// The file is not the one the pipeline pinned.
    #[error(
        "plugin `{path}` does not match its pinned sha256: expected {expected}, the file has {actual}"
    )]
    HashMismatch {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    /// The plugin broke the ABI's rules (a NULL where a string was due,
    /// malformed JSON, invalid UTF-8, an unknown status code).
    #[error("plugin `{path}` broke the ABI in `{function}`: {message}")]
    PluginProtocol {
        path: PathBuf,
        function: &'static str,
        message: String,
    },
    /// A remote executor or world gave no reply within the timeout (the key,
    /// `pvla/executor/...` or `pvla/world/...`, says which): nobody serves the
    /// key, or the serving process died mid-request. An episode loop records
    /// it as a failed episode (`remote::unreachable_outcome`) and goes on.
    #[error("remote `{key}` unreachable: no reply within {timeout:?} ({message})")]
    Unreachable {
        key: String,
        timeout: std::time::Duration,
        message: String,
    },
    /// The remote executor or world answered with an error (its own error
    /// text, or its server refusing the request).
    #[error("remote `{key}` answered with an error: {message}")]
    Remote { key: String, message: String },
    /// The transport to a remote executor or world failed other than by silence (it
    /// could not be opened, a reply did not decode or was of the wrong kind).
    #[error("transport to remote `{key}` failed: {message}")]
    Transport { key: String, message: String },
}

/// A thing that turns slot targets into commands for a world: a planner
/// (targets -> grasp and place poses -> collision-aware joint trajectories)
/// or a policy (observation + typed guidance -> action chunks).
///
/// Lifecycle: constructed from its config, then `reset` at the start of every
/// episode, then `execute` with `step` 0, 1, 2, ...: the runner applies each
/// answer's commands to the world and calls again with the robot's new state
/// until an answer is `done`. An executor never sees the world's object
/// state: only the observation, the slot targets (with a grasp computed from
/// perception where it asks for one) and a collision world whose source is
/// named. Giving up (a planning failure) is an `Ok` step with `done` and a
/// `failure`; `Err` is for calls that could not be carried out at all.
pub trait Executor: Send {
    /// Name, version, kind, consumed slots, commands sent, capabilities.
    fn describe(&self) -> ExecutorDescription;
    /// Forget the previous episode and get ready for `episode`.
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutionError>;
    /// Decide the next commands.
    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError>;
}

/// The scene an executor acts in: a simulator, or a robot with its cameras.
///
/// Lifecycle: constructed from its config, then per episode `reset`, any
/// number of `observe` and `apply`, and `evaluate`, which ends the episode
/// (the world runs out its clock if the benchmark says so) and judges it.
/// What the world knows beyond what a robot sees stays inside it, except
/// through the two explicitly named aids below, which a pipeline must ask
/// for by name and which `pvla run` prints and records.
pub trait World: Send {
    /// Name, version, tasks, accepted commands, robot, camera, capabilities.
    fn describe(&self) -> WorldDescription;
    /// Set up `episode` and return the first observation.
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError>;
    /// What the robot sees now.
    fn observe(&mut self) -> Result<Observation, ExecutionError>;
    /// Carry out one command (refused when the world does not accept its
    /// kind, or the episode is over).
    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError>;
    /// End the episode and judge it.
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError>;
    /// The world's own obstacle boxes (capability `collision_boxes`), for
    /// `[executor] collision = "simulator"`: collision avoidance only.
    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        Err(ExecutionError::NotOffered {
            world: self.describe().name,
            what: "collision_boxes",
        })
    }
    /// A ground-truth grasp of the object under `pick` (robot frame;
    /// capability `grasp_hint`): a debugging aid, never a reported figure.
    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        let _ = pick;
        Err(ExecutionError::NotOffered {
            world: self.describe().name,
            what: "grasp_hint",
        })
    }
}

/// Constructor of a built-in executor from its pipeline `config` table (JSON).
pub type CreateExecutor = fn(&serde_json::Value) -> Result<Box<dyn Executor>, ExecutionError>;

/// A built-in executor, registered with `inventory::submit!`.
pub struct BuiltinExecutor {
    /// The name a pipeline's `[executor] builtin = "..."` uses.
    pub name: &'static str,
    pub create: CreateExecutor,
}

inventory::collect!(BuiltinExecutor);

/// Names of every built-in executor linked into this binary, sorted.
pub fn builtin_names() -> Vec<&'static str> {
    let mut names: Vec<_> = inventory::iter::<BuiltinExecutor>
        .into_iter()
        .map(|b| b.name)
        .collect();
    names.sort_unstable();
    names
}

/// Constructor of a built-in world from its pipeline `config` table (JSON).
pub type CreateWorld = fn(&serde_json::Value) -> Result<Box<dyn World>, ExecutionError>;

/// A built-in world, registered with `inventory::submit!`.
pub struct BuiltinWorld {
    /// The name a pipeline's `[world] builtin = "..."` uses.
    pub name: &'static str,
    pub create: CreateWorld,
}

inventory::collect!(BuiltinWorld);

/// Names of every built-in world linked into this binary, sorted.
pub fn builtin_world_names() -> Vec<&'static str> {
    let mut names: Vec<_> = inventory::iter::<BuiltinWorld>
        .into_iter()
        .map(|b| b.name)
        .collect();
    names.sort_unstable();
    names
}

/// Construct the built-in world `name` with `config`.
pub fn create_builtin_world(
    name: &str,
    config: &serde_json::Value,
) -> Result<Box<dyn World>, ExecutionError> {
    match inventory::iter::<BuiltinWorld>
        .into_iter()
        .find(|b| b.name == name)
    {
        Some(builtin) => (builtin.create)(config),
        None => Err(ExecutionError::UnknownWorld {
            name: name.to_string(),
            known: builtin_world_names().join(", "),
        }),
    }
}

/// Construct the built-in executor `name` with `config`.
pub fn create_builtin(
    name: &str,
    config: &serde_json::Value,
) -> Result<Box<dyn Executor>, ExecutionError> {
    match inventory::iter::<BuiltinExecutor>
        .into_iter()
        .find(|b| b.name == name)
    {
        Some(builtin) => (builtin.create)(config),
        None => Err(ExecutionError::UnknownExecutor {
            name: name.to_string(),
            known: builtin_names().join(", "),
        }),
    }
}
