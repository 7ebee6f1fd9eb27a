//! `pvla run <pipeline.toml>`: the pipeline over its episodes, with the
//! paper's table at the end (see the `pvla_runner` docs for what is written).

use std::path::PathBuf;
use std::process::ExitCode;

use indicatif::{ProgressBar, ProgressStyle};
use pvla_contracts::Pipeline;
use pvla_runner::{EpisodeSelection, RunOptions, RunProgress, RunnerError, run_dir, run_pipeline};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline file.
    pub pipeline: PathBuf,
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
    /// Read every slot's image point from this JSON Lines file instead of
    /// the heads (no model is loaded): an oracle run with a world's ground
    /// truth (plugins/worlds/libero/oracle.py writes one), or points computed
    /// elsewhere. Lift, grasp, executor and world are the pipeline's.
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> ExitCode {
    let pipeline = match Pipeline::load(&args.pipeline) {
        Ok(p) => p,
        Err(e) => {
            eprint!("{}", super::check::render(&e));
            return ExitCode::FAILURE;
        }
    };
    match execute(&pipeline, &args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(RunnerError::Pipeline(e)) => {
            eprint!("{}", super::check::render(&e));
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("pvla run: {e}");
            ExitCode::FAILURE
        }
    }
}

fn execute(pipeline: &Pipeline, args: &Args) -> Result<(), RunnerError> {
    let options = RunOptions {
        out: args.out.clone(),
        seed: args.seed,
        tasks: args.tasks.clone(),
        suite: args.suite.clone(),
        episodes: args
            .episodes
            .as_deref()
            .map(EpisodeSelection::parse)
            .transpose()?,
        resume: args.resume,
        overlays: !args.no_overlays,
        targets: args.targets.clone(),
    };
    let dir = run_dir(pipeline, &options);
    let bar = ProgressBar::hidden();
    if !args.quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes, {msg} (eta {eta})",
        )
        .expect("the template is valid"),
    );
    let mut successes = 0usize;
    let summary = run_pipeline(pipeline, &options, |p| match p {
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
