//! Runs a pipeline over episodes: the loop of ARCHITECTURE.md's data flow.
//!
//! For each episode of the plan ([`plan`]): reset the world (its first
//! observation), build every slot's query from the contract's template, read
//! the slot's typed head ([`perception`]), lift the image point to the robot
//! frame with the pipeline's camera and the observation's depth, compute the
//! grasp and the collision world from the depth image, drive the executor
//! against the world until it is done and let the world judge
//! ([`episode`]), and append the episode's record to `episodes.jsonl`
//! ([`record`]) as soon as it ends. A run may read its slots' points from a
//! file instead of the heads ([`targets`]: an oracle run). [`summary`]
//! turns the records into the paper's table; [`overlay`] draws what each
//! slot pointed at.
//!
//! A record that reaches disk is never lost: the log is appended and flushed
//! per episode, and a resumed run skips exactly the episodes already there.

pub mod episode;
pub mod merge;
pub mod overlay;
pub mod perception;
pub mod plan;
pub mod preflight;
pub mod record;
pub mod run;
pub mod summary;
pub mod targets;

use std::path::PathBuf;

pub use episode::{EpisodeRunner, SlotReader, open_executor, open_world};
pub use merge::merge_shards;
pub use perception::{Perception, Reading, UnseenPhrasing};
pub use plan::{EpisodePlan, EpisodeSelection, PlannedEpisode, Shard};
pub use preflight::{CheckReport, Opened, Reached, check_pipeline, open_pipeline};
pub use record::{EpisodeLog, EpisodeRecord, SlotRecord};
pub use run::{RunOptions, RunProgress, run_dir, run_pipeline};
pub use summary::Summary;
pub use targets::RecordedTargets;

/// Everything that stops a run (an episode that fails is a record, not an error).
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// The pipeline asks for something the loaded model or executor cannot give.
    #[error("{0}")]
    Pipeline(#[from] pvla_contracts::ContractsError),
    /// An image or command at the boundary that does not hold together.
    #[error("{0}")]
    Interface(#[from] pvla_interface::InterfaceError),
    /// The model could not be loaded or run.
    #[error("grounding: {0}")]
    Grounding(#[from] pvla_grounding::GroundingError),
    /// The executor refused a call that is not an episode outcome.
    #[error("executor: {0}")]
    Executor(#[from] pvla_execution::ExecutionError),
    /// A pipeline head that does not fit the model it is read from.
    #[error("[heads.{head}]: {message}")]
    Head { head: String, message: String },
    /// A contract slot the executor cannot consume, or a slot it needs that
    /// the contract lacks.
    #[error("contract and executor disagree: {0}")]
    SlotMismatch(String),
    /// The executor and the world cannot work together (a command the
    /// world does not accept, an aid it does not offer).
    #[error("executor and world disagree: {0}")]
    WorldMismatch(String),
    /// The world's camera contradicts the pipeline's `[camera]`.
    #[error("{0}")]
    CameraMismatch(String),
    /// An argument such as `--episodes` or `--tasks` that does not parse.
    #[error("invalid argument {argument}: {message}")]
    Argument { argument: String, message: String },
    /// A file of the run directory could not be read or written.
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    /// `episodes.jsonl` holds a line that is not a record (other than a
    /// truncated last line, which a resume drops).
    #[error("{}:{line}: {message}", path.display())]
    Log {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// `--resume` against a run directory of another pipeline or plan.
    #[error("cannot resume in {}: {message}", dir.display())]
    Resume { dir: PathBuf, message: String },
    /// `pvla merge` of directories that are not the shards of one run.
    #[error("cannot merge {}: {message}", dir.display())]
    Merge { dir: PathBuf, message: String },
}

impl RunnerError {
    pub(crate) fn io(path: impl Into<PathBuf>, e: impl std::fmt::Display) -> Self {
        RunnerError::Io {
            path: path.into(),
            message: e.to_string(),
        }
    }
}

pub type Result<T, E = RunnerError> = std::result::Result<T, E>;
