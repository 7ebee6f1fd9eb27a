//! What a world says about itself and reports back.
//!
//! A world owns the scene: the simulator, or a robot with its cameras. Its
//! lifecycle is `describe`, then per episode `reset(EpisodeSpec) ->
//! Observation`, any number of `observe` and `apply(Command) ->
//! ApplyReport`, and `evaluate() -> Evaluation`. What it knows beyond what a
//! robot sees (object poses, segmentation) stays inside it: it feeds the
//! success check and training labels, never an executor.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::command::CommandKind;
use crate::execution::{CameraModel, Failure, RobotState};

/// What a world says about itself (`describe`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldDescription {
    pub name: String,
    pub version: String,
    /// The task keys `reset` accepts.
    pub tasks: Vec<String>,
    /// Named lists of those tasks (a benchmark's suites, e.g. `canonical`
    /// and `instructed`): what `[run] suite` and `pvla run --suite` select.
    #[serde(default)]
    pub suites: BTreeMap<String, Vec<String>>,
    /// The commands `apply` accepts.
    pub commands: Vec<CommandKind>,
    /// The robot's model name, e.g. `"wx250s"`.
    pub robot: String,
    /// The arm's joints, in the order of `RobotState::positions` (the
    /// gripper's joints may follow them there).
    pub joint_names: Vec<String>,
    /// The world's control rate: what a step of `end_effector_deltas` or
    /// `joint_velocities` at another rate is resampled to.
    pub control_hz: f64,
    /// The camera observations come from.
    pub camera: CameraModel,
    /// Free-form capability tags: `"collision_boxes"` when the world offers
    /// its own obstacle boxes (for `[executor] collision = "simulator"`),
    /// `"grasp_hint"` when it offers a ground-truth grasp for debugging.
    #[serde(default)]
    pub capabilities: Vec<String>,
}

/// What a world reports after applying a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ApplyReport {
    /// The robot's state after the command.
    pub robot: RobotState,
    /// World time since `reset`, seconds.
    pub time_s: f64,
    /// The episode's step budget is spent: further commands are refused
    /// and the runner goes on to `evaluate`.
    pub episode_over: bool,
}

/// The world's judgement of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub success: bool,
    /// The stage that failed, by the world's own facts; present exactly
    /// when `success` is false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<Failure>,
    /// Per-stage facts the judgement rests on (e.g. `grasped`, `lifted`,
    /// `on_target`), so a record shows how far an episode got.
    #[serde(default)]
    pub facts: BTreeMap<String, bool>,
    /// World time at the judgement, seconds.
    pub time_s: f64,
}
