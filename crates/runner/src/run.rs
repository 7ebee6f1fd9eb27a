//! A whole run: the plan, the log, the overlays and the summary.

use std::path::{Path, PathBuf};

use pvla_contracts::Pipeline;
use pvla_interface::WorldDescription;

use crate::episode::{EpisodeRunner, SlotReader, planned_tasks};
use crate::overlay;
use crate::plan::{EpisodePlan, EpisodeSelection, Shard};
use crate::preflight::{Opened, open_pipeline};
use crate::record::{EpisodeLog, EpisodeRecord, RunIdentity, ShardOf};
use crate::summary::{ExecutionSetup, Summary};
use crate::targets::RecordedTargets;
use crate::{Result, RunnerError};

/// What the command line may change of the pipeline's `[run]`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Run directory (default: `[run] output`).
    pub out: Option<PathBuf>,
    /// Randomized layouts from this seed (default: `[run] seed`, and without
    /// one the canonical layouts).
    pub seed: Option<u64>,
    /// Only these tasks (default: `[run] suite`'s or `[run] tasks`).
    pub tasks: Option<Vec<String>>,
    /// The tasks of this suite of the world (default: `[run]`'s).
    pub suite: Option<String>,
    /// Only these episodes of each task (default: the first `[run] episodes`).
    pub episodes: Option<EpisodeSelection>,
    /// Continue the run in the directory instead of refusing it.
    pub resume: bool,
    /// Write `overlays/<episode>.png`.
    pub overlays: bool,
    /// Read every slot's point from this targets file instead of the heads
    /// ([`crate::targets`]); no model is loaded.
    pub targets: Option<PathBuf>,
    /// Run only this slice of the plan (`pvla merge` joins the shards).
    pub shard: Option<Shard>,
}

/// Where a run stands, for a progress display.
#[derive(Debug, Clone)]
pub enum RunProgress<'a> {
    /// The plan is known; `done` episodes were already recorded (resume).
    Started { total: usize, done: usize },
    /// An episode was recorded.
    Episode {
        record: &'a EpisodeRecord,
        done: usize,
        total: usize,
    },
}

/// The run directory a pipeline and options write to.
pub fn run_dir(pipeline: &Pipeline, options: &RunOptions) -> PathBuf {
    options
        .out
        .clone()
        .unwrap_or_else(|| pipeline.run.output.value.clone())
}

/// Run `pipeline`: every planned episode not yet in the log, then
/// `summary.json`. Returns the summary of all the run's episodes.
pub fn run_pipeline(
    pipeline: &Pipeline,
    options: &RunOptions,
    mut progress: impl FnMut(RunProgress<'_>),
) -> Result<Summary> {
    let selection = options
        .episodes
        .clone()
        .unwrap_or(EpisodeSelection::First(pipeline.run.episodes));
    let seed = options.seed.or(pipeline.run.seed);
    // Load the model and executor before touching the directory, so a
    // pipeline that cannot run leaves no half-made run behind; the world
    // names a suite's tasks.
    let recorded = options
        .targets
        .as_deref()
        .map(RecordedTargets::load)
        .transpose()?;
    let Opened {
        perception,
        world,
        executor,
    } = open_pipeline(pipeline, recorded.is_none())?;
    let description = world.describe();
    let tasks = planned_tasks(
        pipeline,
        &description,
        options.tasks.as_deref(),
        options.suite.as_deref(),
    )?;
    let mut plan = EpisodePlan::new(&tasks, &selection, seed)?;
    check_tasks(&plan, &description)?;
    let shard = options.shard.map(|shard| ShardOf {
        shard,
        run_plan: plan.episodes.clone(),
    });
    if let Some(s) = &shard {
        plan.episodes = s.shard.select(&s.run_plan);
        if plan.episodes.is_empty() {
            return Err(RunnerError::Argument {
                argument: format!("--shard {}", s.shard),
                message: format!(
                    "the run has {} episodes, so shard {} gets none: use at most {} shards",
                    s.run_plan.len(),
                    s.shard,
                    s.run_plan.len()
                ),
            });
        }
    }
    let reader = match (&recorded, &perception) {
        (Some(targets), _) => {
            targets.check(pipeline, &plan.episodes)?;
            SlotReader::Recorded(targets)
        }
        (None, Some(perception)) => SlotReader::Heads(perception),
        (None, None) => unreachable!("open_pipeline loads the heads when there is no targets file"),
    };
    let dir = run_dir(pipeline, options);
    let identity = RunIdentity {
        pipeline: pipeline.path.clone(),
        plan: plan.episodes.clone(),
        targets: options.targets.clone(),
        fingerprint: Some(pipeline.fingerprint.clone()),
        shard,
    };
    let mut runner = EpisodeRunner::new(pipeline, reader, world, executor)?;
    let setup = ExecutionSetup {
        targets: reader.describe(),
        world: runner.world_description().name.clone(),
        executor: runner.executor_description().name.clone(),
        grasp: runner.grasp_source().as_str().into(),
        collision: pipeline.executor.collision.as_str().into(),
    };
    let (mut log, mut records) = if options.resume {
        EpisodeLog::resume(&dir, &identity)?
    } else {
        (EpisodeLog::create(&dir, &identity)?, Vec::new())
    };
    if options.overlays {
        let d = dir.join("overlays");
        std::fs::create_dir_all(&d).map_err(|e| RunnerError::io(&d, e))?;
    }
    let total = plan.episodes.len();
    progress(RunProgress::Started {
        total,
        done: records.len(),
    });
    for planned in &plan.episodes {
        if records.iter().any(|r| &r.episode == planned) {
            continue;
        }
        let run = runner.run(planned)?;
        let mut record = run.record;
        if let (true, Some(observation)) = (options.overlays, &run.observation) {
            let name = format!("overlays/{}.png", planned.stem());
            let picture = overlay::draw(&observation.rgb, &run.readings)?;
            overlay::save(&picture, &dir.join(&name))?;
            record.overlay = Some(name);
        }
        log.append(&record)?;
        records.push(record);
        progress(RunProgress::Episode {
            record: records.last().expect("just pushed"),
            done: records.len(),
            total,
        });
    }
    // Plan order, whatever order a resumed log has.
    records.sort_by_key(|r| plan.episodes.iter().position(|p| p == &r.episode));
    let summary = Summary::new(
        pipeline.path.display().to_string(),
        setup,
        seed,
        &plan.tasks(),
        &records,
    );
    write_summary(&dir, &summary)?;
    Ok(summary)
}

/// Every planned task (`--tasks` may name others than `[run]`'s) must be
/// one of the world's.
fn check_tasks(plan: &EpisodePlan, world: &WorldDescription) -> Result<()> {
    match plan.tasks().into_iter().find(|t| !world.tasks.contains(t)) {
        None => Ok(()),
        Some(task) => Err(RunnerError::Argument {
            argument: "--tasks".into(),
            message: format!(
                "world `{}` has no task `{task}` (it has {})",
                world.name,
                world.tasks.join(", ")
            ),
        }),
    }
}

pub(crate) fn write_summary(dir: &Path, summary: &Summary) -> Result<()> {
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).expect("the summary serializes");
    std::fs::write(&path, text).map_err(|e| RunnerError::io(&path, e))
}
