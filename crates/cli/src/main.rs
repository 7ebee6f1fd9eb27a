//! The `pvla` command.
//!
//! Each subcommand lives in its own module under `commands/`, with an `Args`
//! struct (clap) and a `run` function returning the process exit code, so a
//! new subcommand is a new file plus one line in [`Command`].

mod commands;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Typed spatial grounding for robot manipulation.
#[derive(Debug, Parser)]
#[command(name = "pvla", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Validate a pipeline file and print the resolved pipeline.
    Check(commands::check::Args),
    /// List the built-in executors and a pipeline's executor, with their describe.
    Plugins(commands::plugins::Args),
    /// Work with executor plugins (`pvla plugin check <path>`).
    Plugin(commands::plugin::Args),
    /// Run a pipeline over its episodes and print the success table.
    Run(commands::run::Args),
    /// Train the grounding experts through the configured stage schedule.
    Train(commands::train::Args),
    /// Score typed heads and the text-coordinate baseline on a data set.
    Eval(commands::eval::Args),
    /// The WidowX Bridge simulator: oracle success table, renders.
    Sim(commands::sim::Args),
    /// Generate labelled training data from the simulator.
    Dataset(commands::dataset::Args),
    /// The robot model the planners share (`pvla robot export`).
    Robot(commands::robot::Args),
    /// Host an executor in this process and serve it over a transport key.
    ServeExecutor(commands::serve::ExecutorArgs),
    /// Host a world in this process and serve it over a transport key.
    ServeWorld(commands::serve::WorldArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Check(args) => commands::check::run(args),
        Command::Plugins(args) => commands::plugins::run(args),
        Command::Plugin(args) => commands::plugin::run(args),
        Command::Run(args) => commands::run::run(args),
        Command::Train(args) => commands::train::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Sim(args) => commands::sim::run(args),
        Command::Dataset(args) => commands::dataset::run(args),
        Command::Robot(args) => commands::robot::run(args),
        Command::ServeExecutor(args) => commands::serve::run_executor(args),
        Command::ServeWorld(args) => commands::serve::run_world(args),
    }
}
