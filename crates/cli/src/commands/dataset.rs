//! `pvla dataset generate`: labelled training scenes from the WidowX simulator.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: DatasetCommand,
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
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Fraction of instructed scenes: two or three sources and two
        /// receptacles, the instruction naming the task's source and any
        /// receptacle it fits, so only the words say which pair is meant.
        #[arg(long, default_value_t = 0.0)]
        instructed: f64,
        /// Fraction of reworded instructions (source and goal named by
        /// colour, noun or category, where unique in the scene).
        #[arg(long, default_value_t = 0.0)]
        reworded: f64,
        /// Worker threads (default: the machine's available parallelism).
        /// The files do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
    },
}

pub fn run(args: Args) -> ExitCode {
    let DatasetCommand::Generate {
        out,
        n,
        seed,
        width,
        height,
        instructed,
        reworded,
        threads,
    } = args.command;
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .max(1);
    let mix = pvla_widowx_sim::dataset::SceneMix {
        instructed,
        reworded,
    };
    let result =
        pvla_widowx_sim::dataset::generate(&out, n, seed, (width, height), mix, threads, |done| {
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
