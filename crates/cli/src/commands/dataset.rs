//! `pvla dataset generate`: labelled training scenes from a simulator: the
//! embedded WidowX sim, or LIBERO's scenes through its venv
//! (`plugins/worlds/libero/dataset.py`).

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: DatasetCommand,
}

/// The simulator a data set's scenes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetWorld {
    /// The embedded WidowX sim (SimplerEnv's Bridge tasks).
    Widowx,
    /// LIBERO's pick-and-place scenes, their own random layouts.
    Libero,
}

#[derive(Debug, clap::Subcommand)]
pub enum DatasetCommand {
    /// Write N randomized, labelled scenes (manifest.json, samples.jsonl, rgb/,
    /// depth/, masks/) into a directory.
    Generate {
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        n: u32,
        #[arg(long)]
        seed: u64,
        /// Where the scenes come from.
        #[arg(long, value_enum, default_value_t = DatasetWorld::Widowx)]
        world: DatasetWorld,
        /// Image width (WidowX: 640; LIBERO: 128, square).
        #[arg(long)]
        width: Option<u32>,
        /// Image height (WidowX: 480; LIBERO: as the width).
        #[arg(long)]
        height: Option<u32>,
        /// Fraction of instructed scenes. WidowX: two or three sources and
        /// two receptacles, the instruction naming the task's source and any
        /// receptacle it fits, so only the words say which pair is meant.
        /// LIBERO: layouts that also give samples naming another source and
        /// goal of the same scene.
        #[arg(long, default_value_t = 0.0)]
        instructed: f64,
        /// Fraction of reworded instructions. WidowX: source and goal named
        /// by colour, noun or category, where unique in the scene. LIBERO:
        /// a unique source still named by where it is ("the bowl next to
        /// the plate"); a source with a twin always is.
        #[arg(long, default_value_t = 0.0)]
        reworded: f64,
        /// Worker threads (LIBERO: processes, each its own simulator;
        /// default: the machine's available parallelism). The files do not
        /// depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// LIBERO: comma-separated suites whose pick-and-place scenes are
        /// drawn (default libero_90).
        #[arg(long, value_delimiter = ',')]
        suites: Vec<String>,
        /// LIBERO: comma-separated task keys instead of whole suites.
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// LIBERO: `SUITE=K` draws each task of SUITE K times as often
        /// (repeatable).
        #[arg(long, value_parser = parse_repeat)]
        repeat: Vec<(String, u32)>,
        /// LIBERO: the render side (the world's `size`), a multiple of the
        /// image side.
        #[arg(long, default_value_t = 256)]
        render: u32,
        /// LIBERO: settle until every object moves slower than this (m/s),
        /// as the evaluation pipeline's `settle_until_still_m_s`.
        #[arg(long)]
        settle_until_still: Option<f64>,
    },
}

pub fn run(args: Args) -> ExitCode {
    let DatasetCommand::Generate {
        out,
        n,
        seed,
        world,
        width,
        height,
        instructed,
        reworded,
        threads,
        suites,
        tasks,
        repeat,
        render,
        settle_until_still,
    } = args.command;
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .max(1);
    match world {
        DatasetWorld::Widowx => {
            if !suites.is_empty()
                || !tasks.is_empty()
                || !repeat.is_empty()
                || settle_until_still.is_some()
            {
                eprintln!(
                    "pvla dataset generate: --suites, --tasks, --repeat and --settle-until-still are for --world libero"
                );
                return ExitCode::FAILURE;
            }
            widowx(
                &out,
                n,
                seed,
                (width.unwrap_or(640), height.unwrap_or(480)),
                instructed,
                reworded,
                threads,
            )
        }
        DatasetWorld::Libero => {
            let size = width.or(height).unwrap_or(128);
            if height.unwrap_or(size) != size {
                eprintln!(
                    "pvla dataset generate --world libero: the images are square (LIBERO's camera), got --width {size} --height {}",
                    height.unwrap_or(size)
                );
                return ExitCode::FAILURE;
            }
            let options = pvla_libero_world::dataset::DatasetOptions {
                out,
                n,
                seed,
                suites,
                tasks,
                repeat,
                size,
                render,
                instructed,
                reworded,
                settle: pvla_libero_world::Settle {
                    until_still_m_s: settle_until_still,
                    ..Default::default()
                },
                workers: threads,
            };
            match pvla_libero_world::dataset::generate(&options) {
                Ok((manifest, records)) => {
                    println!(
                        "checked {} samples ({}x{}, {} with candidates) in {}",
                        records.len(),
                        manifest.width,
                        manifest.height,
                        records
                            .iter()
                            .filter(|r| r.distractors.iter().any(|d| d.role.is_some()))
                            .count(),
                        options.out.display()
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("pvla dataset generate: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

/// `SUITE=K` with K a positive count.
fn parse_repeat(value: &str) -> Result<(String, u32), String> {
    let (suite, k) = value
        .split_once('=')
        .ok_or_else(|| format!("`{value}` is not SUITE=K"))?;
    match k.parse::<u32>() {
        Ok(k) if k >= 1 && !suite.is_empty() => Ok((suite.to_string(), k)),
        _ => Err(format!(
            "`{value}`: K must be a count of at least 1 after a suite name"
        )),
    }
}

fn widowx(
    out: &std::path::Path,
    n: u32,
    seed: u64,
    size: (u32, u32),
    instructed: f64,
    reworded: f64,
    threads: usize,
) -> ExitCode {
    let mix = pvla_datagen::SceneMix {
        instructed,
        reworded,
    };
    let result = pvla_datagen::generate(out, n, seed, size, mix, threads, |done| {
        if done % 50 == 0 || done == n {
            eprintln!("pvla dataset: {done}/{n} samples");
        }
    });
    match result {
        Ok(_) => {
            println!("wrote {n} samples to {}", out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla dataset generate: {e}");
            ExitCode::FAILURE
        }
    }
}
