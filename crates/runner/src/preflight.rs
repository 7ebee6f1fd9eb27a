//! What `pvla run` checks before its first episode, as one step that
//! `pvla check` runs too, so that "valid pipeline" means the run will start.
//!
//! In order: the episode plan of `[run]`, the backbone and the heads its
//! slots read (weights, LoRA names, head sizes), the world and the executor
//! opened with their configs (a plugin is loaded and described, a remote one
//! answers `describe`), the contract's slots against the executor's, the
//! executor's commands and aids against the world's, `[run] tasks` against
//! the world's tasks and the pipeline's camera against the world's.
//!
//! The one difference between the two callers: a remote executor or world
//! that does not answer stops a run, while `pvla check` reports it as "not
//! reachable, not checked" and checks everything else.

use pvla_contracts::{ComponentSource, ContractsError, Location, Pipeline};
use pvla_execution::{ExecutionError, Executor, World};
use pvla_grounding::readout::BackboneInfo;
use pvla_interface::{ExecutorDescription, WorldDescription};

use crate::episode::{
    EpisodeRunner, check_slots, check_world, open_executor, open_world, planned_tasks,
};
use crate::perception::{Perception, UnseenPhrasing};
use crate::plan::{EpisodePlan, EpisodeSelection};
use crate::{Result, RunnerError};

/// A pipeline with everything opened and checked: ready for its first episode.
pub struct Opened {
    /// The backbone and heads; `None` when the run reads its points from a
    /// targets file.
    pub perception: Option<Perception>,
    pub world: Box<dyn World>,
    pub executor: Box<dyn Executor>,
}

/// Open the pipeline's backbone (unless `heads` is false: the points come
/// from elsewhere), world and executor and check that they fit together;
/// any failure stops the run before it touches its directory.
pub fn open_pipeline(pipeline: &Pipeline, heads: bool) -> Result<Opened> {
    let perception = heads.then(|| open_perception(pipeline)).transpose()?;
    let world = open_world(pipeline).map_err(|e| at_source(&pipeline.world.source, e))?;
    let world_description = world.describe();
    check_world(pipeline, &world_description).map_err(|e| placed(pipeline, e))?;
    let executor = open_executor(pipeline).map_err(|e| at_source(&pipeline.executor.source, e))?;
    agree(pipeline, &executor.describe(), &world_description)?;
    Ok(Opened {
        perception,
        world,
        executor,
    })
}

/// What `pvla check` found beyond the file.
#[derive(Debug, Clone)]
pub struct CheckReport {
    /// What the backbone reports for the pipeline camera's image size.
    pub backbone: BackboneInfo,
    pub world: Reached<WorldDescription>,
    pub executor: Reached<ExecutorDescription>,
    /// Episodes `[run]` plans (unknown when a suite's world did not answer).
    pub episodes: Option<usize>,
    /// Slots whose templates their heads were not trained with (warnings).
    pub unseen_phrasings: Vec<UnseenPhrasing>,
}

/// A component that was opened and described, or a remote one that did not
/// answer (the reason), and so was not checked.
#[derive(Debug, Clone)]
pub enum Reached<T> {
    Described(T),
    NotReachable(String),
}

impl<T> Reached<T> {
    fn described(&self) -> Option<&T> {
        match self {
            Reached::Described(d) => Some(d),
            Reached::NotReachable(_) => None,
        }
    }
}

/// Every check [`open_pipeline`] makes, without running an episode; a
/// remote component that does not answer is reported, not an error.
pub fn check_pipeline(pipeline: &Pipeline) -> Result<CheckReport> {
    let camera = &pipeline.camera.camera;
    let perception = open_perception(pipeline)?;
    let backbone = perception
        .backbone_info(camera.width(), camera.height())
        .map_err(|e| located(&pipeline.backbone.checkpoint.at, &e))?;
    let unseen_phrasings = perception.unseen_phrasings().to_vec();
    // The order of `open_pipeline`, so that both stop at the same error.
    let world = reach(open_world(pipeline).map(|w| w.describe()))
        .map_err(|e| at_source(&pipeline.world.source, e))?;
    if let Some(w) = world.described() {
        check_world(pipeline, w).map_err(|e| placed(pipeline, e))?;
    }
    let executor = reach(open_executor(pipeline).map(|e| e.describe()))
        .map_err(|e| at_source(&pipeline.executor.source, e))?;
    match (world.described(), executor.described()) {
        (Some(w), Some(e)) => agree(pipeline, e, w)?,
        (None, Some(e)) => {
            check_slots(pipeline, &e.name, &e.slots).map_err(|e| placed(pipeline, e))?;
        }
        _ => {}
    }
    // A suite's tasks are the world's to name: unknown while it does not answer.
    let tasks = match (world.described(), &pipeline.run.suite) {
        (Some(w), _) => Some(planned_tasks(pipeline, w, None, None)?),
        (None, Some(_)) => None,
        (None, None) => Some(pipeline.run.tasks.iter().map(|t| t.value.clone()).collect()),
    };
    let episodes = tasks
        .map(|tasks| {
            EpisodePlan::new(
                &tasks,
                &EpisodeSelection::First(pipeline.run.episodes),
                pipeline.run.seed,
            )
            .map(|plan| plan.episodes.len())
        })
        .transpose()?;
    Ok(CheckReport {
        backbone,
        world,
        executor,
        episodes,
        unseen_phrasings,
    })
}

/// The backbone and heads; a model that cannot be loaded is reported at the
/// backbone's path, a head that does not fit it at the head.
fn open_perception(pipeline: &Pipeline) -> Result<Perception> {
    Perception::open(pipeline).map_err(|e| match e {
        RunnerError::Head { ref head, .. } => match pipeline.heads.get(head) {
            Some(h) => located(&h.at, &e),
            None => e,
        },
        RunnerError::Grounding(_) => located(&pipeline.backbone.checkpoint.at, &e),
        other => other,
    })
}

/// [`EpisodeRunner::check`], its findings placed in the file.
fn agree(
    pipeline: &Pipeline,
    executor: &ExecutorDescription,
    world: &WorldDescription,
) -> Result<()> {
    EpisodeRunner::check(pipeline, executor, world).map_err(|e| placed(pipeline, e))
}

/// A disagreement placed in the file: a slot disagreement at the executor,
/// a world disagreement at the world, a camera disagreement at `[camera]`.
fn placed(pipeline: &Pipeline, e: RunnerError) -> RunnerError {
    match e {
        RunnerError::SlotMismatch(_) => at_source(&pipeline.executor.source, e),
        RunnerError::WorldMismatch(_) => at_source(&pipeline.world.source, e),
        RunnerError::CameraMismatch(_) => located(&pipeline.camera.at, &e),
        other => other,
    }
}

/// An error of a component, placed at the line that names it (errors the
/// contracts crate already placed keep their place).
fn at_source(source: &ComponentSource, e: RunnerError) -> RunnerError {
    let at = match source {
        ComponentSource::Builtin { name } => &name.at,
        // A file that is not the pinned one is a disagreement with the pin.
        ComponentSource::Plugin {
            sha256: Some(pin), ..
        } if matches!(
            e,
            RunnerError::Executor(ExecutionError::HashMismatch { .. })
        ) =>
        {
            &pin.at
        }
        ComponentSource::Plugin { path, .. } => &path.at,
        ComponentSource::Remote { key, .. } => &key.at,
    };
    match e {
        RunnerError::Pipeline(_) => e,
        other => located(at, &other),
    }
}

fn located(at: &Location, e: &RunnerError) -> RunnerError {
    RunnerError::Pipeline(ContractsError::at(at, e.to_string()))
}

/// An unreachable remote component as a report; every other error stands.
fn reach<T>(opened: Result<T>) -> Result<Reached<T>> {
    match opened {
        Ok(d) => Ok(Reached::Described(d)),
        Err(RunnerError::Executor(e @ ExecutionError::Unreachable { .. })) => {
            Ok(Reached::NotReachable(e.to_string()))
        }
        Err(e) => Err(e),
    }
}
