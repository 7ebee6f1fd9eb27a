//! Executors: whatever turns slot targets in the robot frame into motion.
//!
//! An executor implements [`Executor`]. Built-in executors register a
//! [`BuiltinExecutor`] with `inventory::submit!` and are found by the name a
//! pipeline's `[executor]` gives; third-party executors are shared libraries
//! behind the C ABI of [`abi`] (header `include/pvla_executor.h`), loaded by
//! [`PluginLibrary`] and driven through [`PluginExecutor`], which implements
//! [`Executor`] too, so the rest of the system does not care which kind it
//! holds.
//!
//! - [`abi`]: the `#[repr(C)]` ABI types and constants.
//! - [`host`]: loading a plugin (version check, symbols, sha256 pin).
//! - [`sdk`] and [`export_executor!`]: turning a Rust [`Executor`] into a plugin.
//! - [`conformance`]: the checks `pvla plugin check` runs on a plugin.
//! - [`pick_place`]: the grasp and release places every pick-and-place
//!   planner executor reads from its slot targets.
//! - [`validate_request`] / [`validate_outcome`]: the boundary checks both
//!   sides run.
//! - `remote` (feature `remote`, default): an executor served in its own
//!   process over `pvla-transport` and reached with a timeout. Crates that
//!   need only the trait use `default-features = false` and do not build the
//!   transport.
//!
//! The plugin author's guide is this crate's `README.md`.

pub mod abi;
pub mod conformance;
pub mod drive;
pub mod host;
pub mod pick_place;
#[cfg(feature = "remote")]
pub mod remote;
pub mod sdk;
mod validate;

use std::path::PathBuf;

use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep,
    ExecutorDescription, GraspPose, Observation, SceneBox, WorldDescription,
};

pub use drive::{DriveLimits, DriveReport, drive};
pub use host::{PluginExecutor, PluginLibrary, PluginWorld, WorldLibrary};
pub use sdk::FromConfig;
pub use validate::{
    validate_apply_report, validate_evaluation, validate_grasp, validate_observation,
    validate_outcome, validate_request, validate_scene_boxes, validate_step,
};

/// Errors of this crate: an executor or a world refusing a call, or the host
/// failing to reach or load one.
#[derive(Debug, thiserror::Error)]
pub enum ExecutorError {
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
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutorError>;
    /// Decide the next commands.
    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutorError>;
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
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutorError>;
    /// What the robot sees now.
    fn observe(&mut self) -> Result<Observation, ExecutorError>;
    /// Carry out one command (refused when the world does not accept its
    /// kind, or the episode is over).
    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutorError>;
    /// End the episode and judge it.
    fn evaluate(&mut self) -> Result<Evaluation, ExecutorError>;
    /// The world's own obstacle boxes (capability `collision_boxes`), for
    /// `[executor] collision = "simulator"`: collision avoidance only.
    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutorError> {
        Err(ExecutorError::NotOffered {
            world: self.describe().name,
            what: "collision_boxes",
        })
    }
    /// A ground-truth grasp of the object under `pick` (robot frame;
    /// capability `grasp_hint`): a debugging aid, never a reported figure.
    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutorError> {
        let _ = pick;
        Err(ExecutorError::NotOffered {
            world: self.describe().name,
            what: "grasp_hint",
        })
    }
}

/// Constructor of a built-in executor from its pipeline `config` table (JSON).
pub type CreateExecutor = fn(&serde_json::Value) -> Result<Box<dyn Executor>, ExecutorError>;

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
pub type CreateWorld = fn(&serde_json::Value) -> Result<Box<dyn World>, ExecutorError>;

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
) -> Result<Box<dyn World>, ExecutorError> {
    match inventory::iter::<BuiltinWorld>
        .into_iter()
        .find(|b| b.name == name)
    {
        Some(builtin) => (builtin.create)(config),
        None => Err(ExecutorError::UnknownWorld {
            name: name.to_string(),
            known: builtin_world_names().join(", "),
        }),
    }
}

/// Construct the built-in executor `name` with `config`.
pub fn create_builtin(
    name: &str,
    config: &serde_json::Value,
) -> Result<Box<dyn Executor>, ExecutorError> {
    match inventory::iter::<BuiltinExecutor>
        .into_iter()
        .find(|b| b.name == name)
    {
        Some(builtin) => (builtin.create)(config),
        None => Err(ExecutorError::UnknownExecutor {
            name: name.to_string(),
            known: builtin_names().join(", "),
        }),
    }
}
