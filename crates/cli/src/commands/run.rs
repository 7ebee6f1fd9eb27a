//! `pvla run <pipeline.toml>`: the pipeline over its episodes, with the
//! paper's table at the end (see the `pvla_runner` docs for what is written).

use std::path::PathBuf;
use std::process::ExitCode;

use indicatif::{ProgressBar, ProgressStyle};
use pvla_contracts::Pipeline;
use pvla_runner::{
    EpisodeSelection, RunOptions, RunProgress, RunnerError, Shard, run_dir, run_pipeline,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline file.
    pub pipeline: PathBuf,
    #[command(flatten)]
    pub plan: PlanArgs,
    /// Read every slot's image point from this JSON Lines file instead of
    /// the heads (no model is loaded): an oracle run with a world's ground
    /// truth (`pvla sim oracle` and plugins/worlds/libero/oracle.py write
    /// one), or points computed elsewhere. Lift, grasp, executor and world
    /// are the pipeline's.
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Run only shard I of N (`0/4` to `3/4`): episode k of the plan is
    /// shard k mod N's, so each shard holds a share of every task. Each
    /// shard writes its own run directory (`--out`); `pvla merge` joins
    /// them into the whole run (docs/cluster.md).
    #[arg(long)]
    pub shard: Option<String>,
    /// Episodes in flight at once (default: `[run] workers`, else 1), each
    /// worker with its own world and executor; the records are the serial
    /// run's, in the log in the order they finish.
    #[arg(long)]
    pub workers: Option<u32>,
}

/// Which episodes a run plans and where it writes them: what `pvla run`,
/// `pvla sim oracle` and `pvla sim targets` share, with one meaning each.
#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// Run directory (default: the pipeline's `[run] output`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Randomized layouts drawn from this seed instead of the canonical ones
    /// (at most 2^53 - 1, so records stay exact in double-based JSON readers).
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=pvla_interface::MAX_JSON_SAFE_SEED))]
    pub seed: Option<u64>,
    /// Only these tasks, comma-separated (default: `[run] suite`'s or `[run] tasks`).
    #[arg(long, value_delimiter = ',', conflicts_with = "suite")]
    pub tasks: Option<Vec<String>>,
    /// The tasks of one of the world's suites, e.g. `canonical` or
    /// `instructed` on the WidowX sim (default: `[run]`'s).
    #[arg(long)]
    pub suite: Option<String>,
    /// The first N episodes of each task, or a list such as `0,3,10-12`
    /// (default: `[run] episodes`).
    #[arg(long)]
    pub episodes: Option<String>,
    /// Continue the run in the output directory: episodes already in
    /// `episodes.jsonl` are kept and not run again.
    #[arg(long)]
    pub resume: bool,
    /// Do not write the per-episode overlay pictures.
    #[arg(long)]
    pub no_overlays: bool,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl PlanArgs {
    /// The run options these arguments give, reading points from `targets`.
    pub fn options(&self, targets: Option<PathBuf>) -> Result<RunOptions, RunnerError> {
        Ok(RunOptions {
            out: self.out.clone(),
            seed: self.seed,
            tasks: self.tasks.clone(),
            suite: self.suite.clone(),
            episodes: self
                .episodes
                .as_deref()
                .map(EpisodeSelection::parse)
                .transpose()?,
            resume: self.resume,
            overlays: !self.no_overlays,
            targets,
            shard: None,
            workers: None,
        })
    }
}

pub fn run(args: Args) -> ExitCode {
    with_pipeline(&args.pipeline, "pvla run", |pipeline| {
        let options = RunOptions {
            shard: args.shard.as_deref().map(Shard::parse).transpose()?,
            workers: args.workers,
            ..args.plan.options(args.targets.clone())?
        };
        execute(pipeline, &options, args.plan.quiet)
    })
}

/// Loads `path` and runs `f` on it; a pipeline error is rendered with its
/// location, any other error is printed after `command`.
pub fn with_pipeline(
    path: &std::path::Path,
    command: &str,
    f: impl FnOnce(&Pipeline) -> Result<(), RunnerError>,
) -> ExitCode {
    let pipeline = match Pipeline::load(path) {
        Ok(p) => p,
        Err(e) => {
            eprint!("{}", super::check::render(&e));
            return ExitCode::FAILURE;
        }
    };
    match f(&pipeline) {
        Ok(()) => ExitCode::SUCCESS,
        Err(RunnerError::Pipeline(e)) => {
            eprint!("{}", super::check::render(&e));
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("{command}: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Runs `pipeline` with `options`: the progress bar (unless `quiet`), the
/// table at the end, and where the records are.
pub fn execute(pipeline: &Pipeline, options: &RunOptions, quiet: bool) -> Result<(), RunnerError> {
    let dir = run_dir(pipeline, options);
    let bar = ProgressBar::hidden();
    if !quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes, {msg} (eta {eta})",
        )
        .expect("the template is valid"),
    );
    let mut successes = 0usize;
    let summary = run_pipeline(pipeline, options, |p| match p {
        RunProgress::Started { total, done } => {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
            if done > 0 {
                bar.println(format!(
                    "resuming: {done} of {total} episodes already recorded"
                ));
            }
        }
        RunProgress::Episode { record, done, .. } => {
            successes += usize::from(record.success);
            bar.set_position(done as u64);
            bar.set_message(format!("{successes} succeeded this session"));
        }
    })?;
    bar.finish_and_clear();
    print!("{summary}");
    println!(
        "records: {}, summary: {}",
        dir.join("episodes.jsonl").display(),
        dir.join("summary.json").display()
    );
    Ok(())
}
