//! `pvla sim oracle`, `pvla sim targets` and `pvla sim render`: the WidowX
//! Bridge simulator. The oracle is a targets file run by the runner, never
//! an episode loop of its own.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pvla_contracts::{ComponentSource, Pipeline};
use pvla_interface::MAX_JSON_SAFE_SEED;
use pvla_runner::episode::planned_tasks;
use pvla_runner::{EpisodePlan, EpisodeSelection, RunOptions, RunnerError, run_dir};
use pvla_widowx_sim::camera::simpler_camera;
use pvla_widowx_sim::episode::Episode;
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::render::Lighting;
use pvla_widowx_sim::tasks::SuiteTask;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use pvla_widowx_sim::{SimError, imaging};

use super::run::{self, PlanArgs};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: SimCommand,
}

/// The pipeline the oracle commands read when none is named.
const DEFAULT_PIPELINE: &str = "examples/bridge_widowx.toml";

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Run a pipeline with ground-truth targets: the PICK and PLACE points
    /// (and robot-frame positions) a perfect head would give, read from the
    /// WidowX sim, written to `<run dir>/oracle_targets.jsonl` and run with
    /// `pvla run --targets`: the same episode loop, plan (`--seed`,
    /// `--tasks`, `--episodes`), camera, `[grasp]`, executor, collision
    /// world and table as any run of the pipeline; no model is loaded.
    Oracle {
        /// The pipeline (its world must be the WidowX sim).
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        #[command(flatten)]
        plan: PlanArgs,
    },
    /// Write the ground-truth targets of the episodes a pipeline plans as a
    /// targets file for `pvla run --targets` (slots `pick` and `place`:
    /// normalized image points and robot-frame positions), one JSON line
    /// an episode.
    Targets {
        /// The pipeline whose plan is written (its world must be the WidowX sim).
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        /// Randomized layouts drawn from this seed, as `pvla run --seed` draws them.
        #[arg(long, value_parser = clap::value_parser!(u64).range(..=MAX_JSON_SAFE_SEED))]
        seed: Option<u64>,
        /// Only these tasks, comma-separated (default: the pipeline's `[run]`).
        #[arg(long, value_delimiter = ',', conflicts_with = "suite")]
        tasks: Option<Vec<String>>,
        /// The tasks of one of the sim's suites (`canonical`, `instructed`).
        #[arg(long)]
        suite: Option<String>,
        /// The first N episodes of each task, or a list such as `0,3,10-12`.
        #[arg(long)]
        episodes: Option<String>,
        /// The file to write (refused if it exists).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render one canonical episode's first frame: RGB and a depth picture
    /// (`<out stem>_depth.png`).
    Render {
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 0)]
        episode: u32,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
    },
}

pub fn run(args: Args) -> ExitCode {
    match args.command {
        SimCommand::Oracle { pipeline, plan } => {
            run::with_pipeline(&pipeline, "pvla sim oracle", |p| oracle(p, &plan))
        }
        SimCommand::Targets {
            pipeline,
            seed,
            tasks,
            suite,
            episodes,
            out,
        } => run::with_pipeline(&pipeline, "pvla sim targets", |p| {
            let episodes = episodes
                .as_deref()
                .map(EpisodeSelection::parse)
                .transpose()?;
            let lines = targets_lines(p, seed, tasks.as_deref(), suite.as_deref(), episodes)?;
            write_new(&out, &lines)?;
            println!("{}: {} episodes", out.display(), lines.lines().count());
            Ok(())
        }),
        SimCommand::Render {
            task,
            episode,
            out,
            width,
            height,
        } => match render(&task, episode, &out, width, height) {
            Ok(code) => code,
            Err(e) => {
                eprintln!("pvla sim: {e}");
                ExitCode::FAILURE
            }
        },
    }
}

/// `pvla sim oracle`: the targets of the run's plan into its directory,
/// then the run with them.
fn oracle(pipeline: &Pipeline, plan: &PlanArgs) -> Result<(), RunnerError> {
    let options = plan.options(None)?;
    let dir = run_dir(pipeline, &options);
    let path = dir.join("oracle_targets.jsonl");
    let lines = targets_lines(
        pipeline,
        options.seed,
        options.tasks.as_deref(),
        options.suite.as_deref(),
        options.episodes.clone(),
    )?;
    match std::fs::read_to_string(&path) {
        // A resumed run keeps its targets: the same plan gives the same lines.
        Ok(existing) if options.resume && existing == lines => {}
        Ok(_) => {
            return Err(RunnerError::Resume {
                dir,
                message: format!(
                    "{} holds the targets of another oracle run; choose another --out",
                    path.display()
                ),
            });
        }
        Err(_) => {
            std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
            write_new(&path, &lines)?;
        }
    }
    let options = RunOptions {
        targets: Some(path),
        ..options
    };
    run::execute(pipeline, &options, plan.quiet)
}

/// The targets lines of every episode `pipeline` plans with these
/// arguments, read from a built-in WidowX sim made with its `[world]`
/// config.
fn targets_lines(
    pipeline: &Pipeline,
    seed: Option<u64>,
    tasks: Option<&[String]>,
    suite: Option<&str>,
    episodes: Option<EpisodeSelection>,
) -> Result<String, RunnerError> {
    let sim = |e: SimError| RunnerError::Argument {
        argument: "[world]".into(),
        message: e.to_string(),
    };
    if let ComponentSource::Builtin { name } = &pipeline.world.source
        && name.value != pvla_widowx_sim::world::NAME
    {
        return Err(pvla_contracts::ContractsError::at(
            &name.at,
            format!(
                "the oracle reads the ground truth of the WidowX sim (`{}`), not of `{}`",
                pvla_widowx_sim::world::NAME,
                name.value
            ),
        )
        .into());
    }
    let config = SimConfig::from_json(&pipeline.world.config)?;
    let mut reference = WidowXWorld::new(config).map_err(sim)?;
    let description = pvla_execution::World::describe(&reference);
    let tasks = planned_tasks(pipeline, &description, tasks, suite)?;
    let selection = episodes.unwrap_or(EpisodeSelection::First(pipeline.run.episodes));
    let plan = EpisodePlan::new(&tasks, &selection, seed.or(pipeline.run.seed))?;
    let mut lines = String::new();
    for planned in &plan.episodes {
        lines.push_str(&oracle::targets_line(&mut reference, &planned.spec()).map_err(sim)?);
        lines.push('\n');
    }
    Ok(lines)
}

fn io(path: &Path, e: std::io::Error) -> RunnerError {
    RunnerError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes `text` to a file that must not exist yet.
fn write_new(path: &Path, text: &str) -> Result<(), RunnerError> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| io(path, e))?;
    std::io::Write::write_all(&mut file, text.as_bytes()).map_err(|e| io(path, e))
}

fn render(
    key: &str,
    episode: u32,
    out: &std::path::Path,
    width: u32,
    height: u32,
) -> Result<ExitCode, SimError> {
    let (assignment, layout) = SuiteTask::from_key(key)?.episode(episode, None)?;
    let camera = simpler_camera(width, height)?;
    let scene = Episode::new(assignment, layout)?;
    let frame = scene.render(&camera, &Lighting::default());
    imaging::save_rgb(&frame, out)?;
    let stem = out
        .file_stem()
        .map_or("render".into(), |s| s.to_string_lossy().into_owned());
    let depth = out.with_file_name(format!("{stem}_depth.png"));
    imaging::save_depth_visualisation(&frame, &depth)?;
    println!("wrote {} and {}", out.display(), depth.display());
    Ok(ExitCode::SUCCESS)
}
