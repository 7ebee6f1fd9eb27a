//! `pvla sim oracle`, `pvla sim targets` and `pvla sim render`: the WidowX
//! Bridge simulator.

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_interface::{CollisionSource, EpisodeSpec, FailureStage, MAX_JSON_SAFE_SEED};
use pvla_widowx_sim::camera::simpler_camera;
use pvla_widowx_sim::episode::Episode;
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::render::Lighting;
use pvla_widowx_sim::tasks::{EPISODES_PER_TASK, Suite, SuiteTask};
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use pvla_widowx_sim::{SimError, imaging};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: SimCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Run every canonical episode with ground-truth targets (the PICK and
    /// PLACE points a perfect head would give), grasps from perception, the
    /// built-in planner executor against the widowx-sim world, and print the
    /// success table.
    Oracle {
        /// A task key (spoon_on_towel, carrot_on_plate, stack_cube,
        /// eggplant_in_basket, or an instructed one: instructed_spoon,
        /// instructed_carrot, instructed_green_block, instructed_eggplant),
        /// `all` (the four canonical tasks) or `instructed` (the four
        /// instructed ones: several sources and receptacles in the scene,
        /// the instruction naming one of each).
        #[arg(long, default_value = "all")]
        task: String,
        /// Run random layouts instead of the canonical episodes: episode `i`
        /// is the layout of seed `S + i` (`S + i` at most 2^53 - 1).
        #[arg(long, value_parser = clap::value_parser!(u64).range(..=MAX_JSON_SAFE_SEED))]
        seed: Option<u64>,
        /// How many random layouts per task (with `--seed`).
        #[arg(long, requires = "seed", default_value_t = EPISODES_PER_TASK)]
        episodes: u32,
        /// Take the grasp from the simulator's object boxes instead of
        /// perception: a debugging aid, never a reported figure.
        #[arg(long)]
        grasp_hint: bool,
        /// Where the planner's obstacles come from: depth, simulator or none.
        #[arg(long, default_value = "depth")]
        collision: String,
        /// The built-in executor that moves the arm: `motion-planner` (joint
        /// trajectories) or `cartesian-planner` (end-effector deltas through
        /// the sim's end-effector controller).
        #[arg(long, default_value = pvla_motion_planner::NAME)]
        executor: String,
        /// The executor's config table as JSON (default: `{}`; for
        /// `cartesian-planner`, the WidowX 250s tool axes).
        #[arg(long)]
        executor_config: Option<String>,
    },
    /// Write the ground-truth targets of episodes as a targets file for
    /// `pvla run --targets` (slots `pick` and `place`: the oracle's points
    /// and robot-frame positions), one JSON line an episode.
    Targets {
        /// A task key, `all` or `instructed` (as for `oracle`).
        #[arg(long, default_value = "all")]
        task: String,
        /// Randomized layouts as `pvla run --seed S` draws them, instead of
        /// the canonical ones.
        #[arg(long, value_parser = clap::value_parser!(u64).range(..=MAX_JSON_SAFE_SEED))]
        seed: Option<u64>,
        /// Episodes per task (default: the 24 canonical layouts).
        #[arg(long, default_value_t = EPISODES_PER_TASK)]
        episodes: u32,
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
    let result = match args.command {
        SimCommand::Oracle {
            task,
            seed,
            episodes,
            grasp_hint,
            collision,
            executor,
            executor_config,
        } => run_oracle(
            &task,
            seed,
            episodes,
            grasp_hint,
            &collision,
            (&executor, executor_config.as_deref()),
        ),
        SimCommand::Targets {
            task,
            seed,
            episodes,
            out,
        } => write_targets(&task, seed, episodes, &out),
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

/// What `pvla sim targets` writes in each line's `source`.
const TARGETS_SOURCE: &str = "widowx-sim ground truth (pvla sim targets)";

fn write_targets(
    key: &str,
    seed: Option<u64>,
    episodes: u32,
    out: &std::path::Path,
) -> Result<ExitCode, SimError> {
    if seed.is_none() && episodes > EPISODES_PER_TASK {
        return Err(SimError::InvalidArgument(format!(
            "--episodes {episodes}: there are {EPISODES_PER_TASK} canonical layouts per task (pass --seed for more)"
        )));
    }
    let mut world = WidowXWorld::new(SimConfig::default())?;
    let mut lines = String::new();
    for task in tasks(key)? {
        for episode in 0..episodes {
            let spec = EpisodeSpec {
                task: task.key(),
                episode,
                seed: seed.map(|s| pvla_runner::plan::layout_seed(s, &task.key(), episode)),
            };
            let Some(t) = oracle::projected_targets(&mut world, &spec)? else {
                return Err(SimError::InvalidArgument(format!(
                    "task `{}` episode {episode}: a target is behind the camera",
                    spec.task
                )));
            };
            let slot = |point: [f64; 2], position: glam::DVec3| serde_json::json!({ "point": point, "position": position.to_array() });
            let mut line = serde_json::json!({
                "task": spec.task,
                "episode": episode,
                "source": TARGETS_SOURCE,
                "slots": {
                    "pick": slot(t.pick_point, t.targets.pick),
                    "place": slot(t.place_point, t.targets.place),
                },
            });
            if let Some(s) = spec.seed {
                line["seed"] = s.into();
            }
            lines.push_str(&line.to_string());
            lines.push('\n');
        }
    }
    let io = |e: std::io::Error| SimError::Io {
        path: out.display().to_string(),
        message: e.to_string(),
    };
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(out)
        .map_err(io)?;
    std::io::Write::write_all(&mut file, lines.as_bytes()).map_err(io)?;
    println!("{}: {} episodes", out.display(), lines.lines().count());
    Ok(ExitCode::SUCCESS)
}

/// `all`: the canonical suite's four tasks; `instructed`: the instructed
/// suite's; otherwise one task key of either suite.
fn tasks(key: &str) -> Result<Vec<SuiteTask>, SimError> {
    let suite = |suite: Suite| {
        SuiteTask::all()
            .into_iter()
            .filter(|t| t.suite == suite)
            .collect()
    };
    match key {
        "all" => Ok(suite(Suite::Canonical)),
        "instructed" => Ok(suite(Suite::Instructed)),
        _ => Ok(vec![SuiteTask::from_key(key)?]),
    }
}

/// The executor `pvla sim oracle` drives: its name and config.
fn oracle_executor(
    name: &str,
    config: Option<&str>,
) -> Result<Box<dyn pvla_executors::Executor>, SimError> {
    let config = match config {
        Some(text) => serde_json::from_str(text).map_err(|e| {
            SimError::InvalidArgument(format!("--executor-config is not a JSON table: {e}"))
        })?,
        // This command's robot is always the WidowX 250s: its tool frame
        // (`ee_gripper_link`) points x out of the gripper and closes along y.
        None if name == pvla_cartesian_planner::NAME => serde_json::json!({
            "approach_axis": [1.0, 0.0, 0.0],
            "closing_axis": [0.0, 1.0, 0.0],
        }),
        None => serde_json::Value::Null,
    };
    pvla_executors::create_builtin(name, &config)
        .map_err(|e| SimError::InvalidArgument(format!("--executor {name}: {e}")))
}

fn run_oracle(
    key: &str,
    seed: Option<u64>,
    episodes: u32,
    grasp_hint: bool,
    collision: &str,
    (executor, executor_config): (&str, Option<&str>),
) -> Result<ExitCode, SimError> {
    if seed.is_some() && episodes == 0 {
        return Err(SimError::InvalidArgument(
            "--episodes must be at least 1".into(),
        ));
    }
    if let Some(seed) = seed
        && seed + u64::from(episodes - 1) > MAX_JSON_SAFE_SEED
    {
        return Err(SimError::InvalidArgument(format!(
            "--seed {seed} with --episodes {episodes} draws seeds past 2^53 - 1 \
             ({MAX_JSON_SAFE_SEED}), which JSON readers that parse numbers as doubles round"
        )));
    }
    let collision = match collision {
        "depth" => CollisionSource::Depth,
        "simulator" => CollisionSource::Simulator,
        "none" => CollisionSource::None,
        other => {
            return Err(SimError::InvalidArgument(format!(
                "--collision must be depth, simulator or none, got `{other}`"
            )));
        }
    };
    match seed {
        Some(seed) => println!("random layouts: seed {seed}, {episodes} per task"),
        None => println!("canonical layouts: {EPISODES_PER_TASK} per task"),
    }
    println!(
        "world widowx-sim, executor {executor}, grasps from {}, collision world from {collision}",
        if grasp_hint {
            "simulator [DEBUG AID: not a reported figure]"
        } else {
            "perception"
        }
    );
    println!(
        "{:<20} {:>8} {:>9} {:>6} {:>9} {:>6} {:>9} {:>6} {:>12}",
        "task", "success", "rate", "grasp", "transfer", "place", "planning", "other", "plan s/ep"
    );
    let mut world = WidowXWorld::new(SimConfig {
        grasp_hint,
        ..SimConfig::default()
    })?;
    let mut planner = oracle_executor(executor, executor_config)?;
    for task in tasks(key)? {
        let specs: Vec<EpisodeSpec> = match seed {
            Some(seed) => (0..episodes)
                .map(|i| EpisodeSpec {
                    task: task.key(),
                    episode: i,
                    seed: Some(seed + u64::from(i)),
                })
                .collect(),
            None => (0..EPISODES_PER_TASK)
                .map(|episode| EpisodeSpec {
                    task: task.key(),
                    episode,
                    seed: None,
                })
                .collect(),
        };
        let mut results = Vec::new();
        for spec in &specs {
            results.push(oracle::run_episode(
                &mut world,
                planner.as_mut(),
                spec,
                collision,
            )?);
        }
        let n = results.len();
        let ok = results.iter().filter(|r| r.success).count();
        let stage = |s: FailureStage| {
            results
                .iter()
                .filter(|r| r.failure.as_ref().is_some_and(|f| f.stage == s))
                .count()
        };
        let planning: f64 = results.iter().map(|r| r.planning_s).sum::<f64>() / n as f64;
        println!(
            "{:<20} {:>5}/{:<2} {:>8.1}% {:>6} {:>9} {:>6} {:>9} {:>6} {:>12.4}",
            task.key(),
            ok,
            n,
            100.0 * ok as f64 / n as f64,
            stage(FailureStage::Grasp),
            stage(FailureStage::Transfer),
            stage(FailureStage::Place),
            stage(FailureStage::Planning),
            stage(FailureStage::Other),
            planning
        );
        for r in results.iter().filter(|r| !r.success) {
            if let Some(f) = &r.failure {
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
