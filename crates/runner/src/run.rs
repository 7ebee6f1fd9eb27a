//! A whole run: the plan, the log, the overlays and the summary.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use pvla_contracts::{ComponentSource, Pipeline};
use pvla_interface::WorldDescription;

use crate::episode::{
    EpisodeRun, EpisodeRunner, SlotReader, open_executor, open_world, planned_tasks,
};
use crate::overlay;
use crate::plan::{EpisodePlan, EpisodeSelection, PlannedEpisode, Shard};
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
    /// Episodes in flight at once (default: `[run] workers`).
    pub workers: Option<u32>,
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
    let workers = requested_workers(pipeline, options)?;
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
    let pending: Vec<PlannedEpisode> = plan
        .episodes
        .iter()
        .filter(|planned| !records.iter().any(|r| &r.episode == *planned))
        .cloned()
        .collect();
    // At most one worker per episode left.
    let workers = (workers as usize).min(pending.len()).max(1);
    // Every finished episode, whichever worker ran it: its overlay, its
    // line in the log, the progress display. Only this thread writes.
    let mut finish = |run: EpisodeRun| -> Result<()> {
        let mut record = run.record;
        if let (true, Some(observation)) = (options.overlays, &run.observation) {
            let name = format!("overlays/{}.png", record.episode.stem());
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
        Ok(())
    };
    if workers == 1 {
        for planned in &pending {
            finish(runner.run(planned)?)?;
        }
    } else {
        let mut runners = vec![runner];
        for _ in 1..workers {
            let world = open_world(pipeline)?;
            let executor = open_executor(pipeline)?;
            runners.push(EpisodeRunner::new(pipeline, reader, world, executor)?);
        }
        run_workers(runners, &pending, &mut finish)?;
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

/// How many workers the run asks for: `--workers`, else `[run] workers`.
/// A remote world or executor serves one episode at a time, so it takes
/// one worker.
fn requested_workers(pipeline: &Pipeline, options: &RunOptions) -> Result<u32> {
    let asked = options.workers.unwrap_or(pipeline.run.workers);
    if asked == 0 {
        return Err(RunnerError::Argument {
            argument: "--workers 0".into(),
            message: "a run needs at least one worker".into(),
        });
    }
    if asked > 1 {
        for (what, source) in [
            ("world", &pipeline.world.source),
            ("executor", &pipeline.executor.source),
        ] {
            if let ComponentSource::Remote { key, .. } = source {
                return Err(RunnerError::Argument {
                    argument: format!("--workers {asked}"),
                    message: format!(
                        "the {what} is remote (`{}`): its server runs one episode at a time, \
                         so workers would share it; serve one per machine and run shards \
                         instead (docs/cluster.md)",
                        key.value
                    ),
                });
            }
        }
    }
    Ok(asked)
}

/// The `pending` episodes on `runners`, one thread each: runner `w` takes
/// episodes `w`, `w + n`, `w + 2n`, ... of `pending` (a fixed schedule:
/// a run with the same workers gives every world the same sequence), and
/// `finish` takes each finished episode on this thread as it comes. The
/// first error stops every worker after its current episode; the episodes
/// finished by then are recorded.
fn run_workers(
    runners: Vec<EpisodeRunner<'_>>,
    pending: &[PlannedEpisode],
    finish: &mut dyn FnMut(EpisodeRun) -> Result<()>,
) -> Result<()> {
    let n = runners.len();
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let (sender, finished) = mpsc::channel::<Result<EpisodeRun>>();
        for (w, mut runner) in runners.into_iter().enumerate() {
            let sender = sender.clone();
            let stop = &stop;
            scope.spawn(move || {
                for planned in pending.iter().skip(w).step_by(n) {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let run = runner.run(planned);
                    let failed = run.is_err();
                    if sender.send(run).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(sender);
        let mut first_error = None;
        for run in finished {
            if let Err(e) = run.and_then(&mut *finish) {
                stop.store(true, Ordering::Relaxed);
                first_error.get_or_insert(e);
            }
        }
        first_error.map_or(Ok(()), Err)
    })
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
