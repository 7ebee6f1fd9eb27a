//! The `pvla` command.
//!
//! Each subcommand lives in its own module under `commands/`, with an `Args`
//! struct (clap) and a `run` function returning the process exit code, so a
//! new subcommand is a new file plus one line in [`Command`].

mod commands;

// Built-in executors register themselves with `inventory`; naming the crate
// keeps it linked into the binary (the planner is named by `pvla sim`).
use pvla_cartesian_planner as _;
use pvla_libero_world as _;
use pvla_nora as _;
use pvla_openpi as _;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Typed spatial grounding for robot manipulation.
#[derive(Debug, Parser)]
#[command(name = "pvla", version, about, propagate_version = true)]
struct Cli {
    /// More log events on stderr: `-v` info, `-vv` debug, `-vvv` trace
    /// (`RUST_LOG`, when set, decides instead).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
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
    /// Join the shard directories of one run (`pvla run --shard I/N`) into one run and table.
    Merge(commands::merge::Args),
    /// Train the grounding experts through the configured stage schedule.
    #[cfg(feature = "training")]
    Train(commands::train::Args),
    /// Score typed heads and the text-coordinate baseline on a data set.
    #[cfg(feature = "training")]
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
    crash_on_fault_signals();
    let serving = matches!(
        cli.command,
        Command::ServeExecutor(_) | Command::ServeWorld(_)
    );
    init_logging(cli.verbose, serving);
    // Servers keep ignoring SIGPIPE: a client that goes away must not take
    // them down (their sockets report EPIPE as an error instead).
    if !serving {
        restore_sigpipe();
    }
    match cli.command {
        Command::Check(args) => commands::check::run(args),
        Command::Plugins(args) => commands::plugins::run(args),
        Command::Plugin(args) => commands::plugin::run(args),
        Command::Run(args) => commands::run::run(args),
        Command::Merge(args) => commands::merge::run(args),
        #[cfg(feature = "training")]
        Command::Train(args) => commands::train::run(args),
        #[cfg(feature = "training")]
        Command::Eval(args) => commands::eval::run(args),
        Command::Sim(args) => commands::sim::run(args),
        Command::Dataset(args) => commands::dataset::run(args),
        Command::Robot(args) => commands::robot::run(args),
        Command::ServeExecutor(args) => commands::serve::run_executor(args),
        Command::ServeWorld(args) => commands::serve::run_world(args),
    }
}

/// The libraries log through `tracing`; this is their one subscriber, on
/// stderr. `RUST_LOG` (an `EnvFilter` directive list) wins when set; else
/// warnings only, a server's per-call events too, and more with each `-v`.
/// Zenoh is one level quieter than ours: it warns on every reconnect try.
fn init_logging(verbose: u8, serving: bool) {
    use tracing_subscriber::EnvFilter;
    let default = match (verbose, serving) {
        (0, false) => "warn,zenoh=error",
        (0, true) => "warn,zenoh=error,pvla_remote=info",
        (1, _) => "info,zenoh=warn",
        (2, _) => "debug,zenoh=info",
        _ => "trace",
    };
    let filter = match std::env::var("RUST_LOG") {
        Ok(directives) if !directives.trim().is_empty() => EnvFilter::try_new(&directives)
            .unwrap_or_else(|e| {
                eprintln!(
                    "warning: RUST_LOG={directives:?} is not a filter ({e}); using {default:?}"
                );
                EnvFilter::new(default)
            }),
        _ => EnvFilter::new(default),
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// Die quietly of SIGPIPE, as a Unix command does, when the reader of our
/// output goes away (`pvla check x.toml | head -1`): Rust ignores the signal
/// by default, and every later `print!` would panic on the broken pipe.
fn restore_sigpipe() {
    // SAFETY: called at the start of `main`, before any other thread exists;
    // SIG_DFL is a valid disposition for SIGPIPE and no handler is replaced
    // that anything in this process relies on.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Let SIGSEGV and SIGBUS kill the process. Rust's runtime installs a
/// handler for them (to report stack overflows) that, for a signal a plugin
/// raises itself, resets the disposition and returns, so the plugin's first
/// `raise(SIGSEGV)` would be swallowed and its call would seem to succeed.
/// A plugin that crashes must crash: its episode or conformance case fails.
fn crash_on_fault_signals() {
    for signal in [libc::SIGSEGV, libc::SIGBUS] {
        // SAFETY: called at the start of `main`, before any other thread
        // exists or any plugin is loaded; SIG_DFL is a valid disposition.
        unsafe {
            libc::signal(signal, libc::SIG_DFL);
        }
    }
}
