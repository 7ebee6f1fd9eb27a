//! `pvla sim oracle` and `pvla sim render`: the WidowX Bridge simulator.

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_widowx_sim::camera::Camera;
use pvla_widowx_sim::episode::Episode;
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::render::Lighting;
use pvla_widowx_sim::tasks::{EPISODES_PER_TASK, Task};
use pvla_widowx_sim::{SimError, imaging};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: SimCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Run every canonical episode with ground-truth targets and print the
    /// success table.
    Oracle {
        /// A task key (spoon_on_towel, carrot_on_plate, stack_cube,
        /// eggplant_in_basket) or `all`.
        #[arg(long, default_value = "all")]
        task: String,
        /// Run random layouts instead of the canonical episodes: episode `i`
        /// is the layout of seed `S + i`.
        #[arg(long)]
        seed: Option<u64>,
        /// How many random layouts per task (with `--seed`).
        #[arg(long, requires = "seed", default_value_t = EPISODES_PER_TASK)]
        episodes: u32,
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
    let result = match args.command {
        SimCommand::Oracle {
            task,
            seed,
            episodes,
        } => run_oracle(&task, seed, episodes),
        SimCommand::Render {
            task,
            episode,
            out,
            width,
            height,
        } => render(&task, episode, &out, width, height),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("pvla sim: {e}");
            ExitCode::FAILURE
        }
    }
}

fn tasks(key: &str) -> Result<Vec<Task>, SimError> {
    if key == "all" {
        Ok(Task::ALL.to_vec())
    } else {
        Ok(vec![Task::from_key(key)?])
    }
}

fn run_oracle(key: &str, seed: Option<u64>, episodes: u32) -> Result<ExitCode, SimError> {
    if seed.is_some() && episodes == 0 {
        return Err(SimError::InvalidArgument(
            "--episodes must be at least 1".into(),
        ));
    }
    match seed {
        Some(seed) => println!("random layouts: seed {seed}, {episodes} per task"),
        None => println!("canonical layouts: {EPISODES_PER_TASK} per task"),
    }
    println!(
        "{:<20} {:>8} {:>9} {:>6} {:>9} {:>6} {:>9} {:>12}",
        "task", "success", "rate", "grasp", "transfer", "place", "planning", "plan s/ep"
    );
    for task in tasks(key)? {
        let results = match seed {
            Some(seed) => oracle::run_random(task, seed, episodes)?,
            None => oracle::run_task(task, 0..EPISODES_PER_TASK)?,
        };
        let n = results.len();
        let ok = results.iter().filter(|r| r.report.outcome.success).count();
        let stage = |s: pvla_contracts::FailureStage| {
            results
                .iter()
                .filter(|r| {
                    r.report
                        .outcome
                        .failure
                        .as_ref()
                        .is_some_and(|f| f.stage == s)
                })
                .count()
        };
        let planning: f64 = results
            .iter()
            .map(|r| r.report.outcome.timings.planning_s)
            .sum::<f64>()
            / n as f64;
        use pvla_contracts::FailureStage as F;
        println!(
            "{:<20} {:>5}/{:<2} {:>8.1}% {:>6} {:>9} {:>6} {:>9} {:>12.4}",
            task.key(),
            ok,
            n,
            100.0 * ok as f64 / n as f64,
            stage(F::Grasp),
            stage(F::Transfer),
            stage(F::Place),
            stage(F::Planning),
            planning
        );
        for r in results.iter().filter(|r| !r.report.outcome.success) {
            if let Some(f) = &r.report.outcome.failure {
                println!("  episode {:>2}: {} ({})", r.episode, f.stage, f.reason);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn render(
    key: &str,
    episode: u32,
    out: &std::path::Path,
    width: u32,
    height: u32,
) -> Result<ExitCode, SimError> {
    let task = Task::from_key(key)?;
    let camera = Camera::simpler_env().scaled(width, height)?;
    let scene = Episode::new(task, task.canonical_layout(episode)?)?;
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
