//! `pvla plugin check <path>`: the plugin conformance suite, and `pvla
//! plugin check-remote <key>`: its world cases on a world served over a
//! transport (a sidecar in another language, a robot's computer).
//!
//! Each case of `check` runs in a child process (`pvla plugin run-case`,
//! hidden), so a plugin that crashes or hangs on bad input shows up as a
//! failed row, and the table is still printed. `--in-process` runs the cases
//! in this process instead (faster, but a crash ends the check). A remote
//! world cannot crash the checker, so `check-remote` runs in process, each
//! call bounded by `--timeout-ms`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use pvla_conformance::{Case, CaseResult, ConformanceOptions, SubprocessRunner, Verdict};
use pvla_contracts::EpisodeSpec;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: PluginCommand,
}

#[derive(Debug, clap::Subcommand)]
enum PluginCommand {
    /// Run the conformance suite on a plugin library and print a table of results.
    Check(CheckArgs),
    /// Run the world cases on a world served over a transport
    /// (`pvla/world/<name>`) and print the table.
    CheckRemote(CheckRemoteArgs),
    /// Run one conformance case and print its result as JSON (used by `check`).
    #[command(hide = true)]
    RunCase(RunCaseArgs),
}

/// The plugin under test and the inputs the cases use.
#[derive(Debug, Clone, clap::Args)]
struct Target {
    /// The plugin shared library.
    path: PathBuf,
    /// A config the plugin accepts, as a JSON object (the pipeline's
    /// `[executor] config` table).
    #[arg(long, default_value = "{}")]
    config: String,
    /// For a library that exports both an executor and a world: the
    /// world's config (default: `--config`).
    #[arg(long)]
    world_config: Option<String>,
    /// An executor config under which the plugin's episode must end in a
    /// failure (case `execute_failure_config`; skipped without it).
    #[arg(long)]
    failure_config: Option<String>,
    /// Refuse the file unless its sha256 is this (64 hex digits).
    #[arg(long)]
    sha256: Option<String>,
    /// Task key passed to `reset`.
    #[arg(long, default_value = "conformance")]
    task: String,
    /// Episode index passed to `reset`.
    #[arg(long, default_value_t = 0)]
    episode: u32,
}

impl Target {
    fn options(&self) -> Result<ConformanceOptions, String> {
        if let Some(sha) = &self.sha256
            && (sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()))
        {
            return Err(format!("--sha256 must be 64 hex digits, got {sha:?}"));
        }
        let config: serde_json::Value = serde_json::from_str(&self.config)
            .map_err(|e| format!("--config {:?} is not JSON: {e}", self.config))?;
        if !config.is_object() {
            return Err(format!("--config must be a JSON object, got {config}"));
        }
        Ok(ConformanceOptions {
            plugin: self.path.clone(),
            sha256: self.sha256.clone(),
            config,
            world_config: optional_object("--world-config", self.world_config.as_deref())?,
            failure_config: optional_object("--failure-config", self.failure_config.as_deref())?,
            episode: EpisodeSpec {
                task: self.task.clone(),
                episode: self.episode,
                seed: None,
            },
        })
    }

    /// The same target as command-line arguments, for a child process.
    fn to_args(&self) -> Vec<std::ffi::OsString> {
        let mut args: Vec<std::ffi::OsString> = vec![
            self.path.clone().into(),
            "--config".into(),
            self.config.clone().into(),
            "--task".into(),
            self.task.clone().into(),
            "--episode".into(),
            self.episode.to_string().into(),
        ];
        if let Some(sha) = &self.sha256 {
            args.extend(["--sha256".into(), sha.into()]);
        }
        if let Some(config) = &self.world_config {
            args.extend(["--world-config".into(), config.into()]);
        }
        if let Some(config) = &self.failure_config {
            args.extend(["--failure-config".into(), config.into()]);
        }
        args
    }
}

/// The JSON object given with `flag`, if any.
fn optional_object(flag: &str, text: Option<&str>) -> Result<Option<serde_json::Value>, String> {
    let Some(text) = text else {
        return Ok(None);
    };
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("{flag} {text:?} is not JSON: {e}"))?;
    if !value.is_object() {
        return Err(format!("{flag} must be a JSON object, got {value}"));
    }
    Ok(Some(value))
}

#[derive(Debug, clap::Args)]
struct CheckArgs {
    #[command(flatten)]
    target: Target,
    /// Run every case in this process instead of one child process per case.
    #[arg(long)]
    in_process: bool,
    /// Seconds a case may run before its process is killed (in process: the
    /// check reports the case and exits).
    #[arg(long, default_value_t = 30)]
    timeout_s: u64,
}

#[derive(Debug, clap::Args)]
struct CheckRemoteArgs {
    /// The key the world is served on: `pvla/world/<name>`.
    key: String,
    #[command(flatten)]
    transport: super::serve::TransportArgs,
    /// How long each call waits for its reply, in milliseconds.
    #[arg(long, default_value_t = 30_000)]
    timeout_ms: u64,
}

#[derive(Debug, clap::Args)]
struct RunCaseArgs {
    #[command(flatten)]
    target: Target,
    /// The case to run.
    #[arg(long)]
    case: String,
}

pub fn run(args: Args) -> ExitCode {
    match args.command {
        PluginCommand::Check(args) => check(args),
        PluginCommand::CheckRemote(args) => check_remote(args),
        PluginCommand::RunCase(args) => run_case(args),
    }
}

fn check(args: CheckArgs) -> ExitCode {
    let options = match args.target.options() {
        Ok(options) => options,
        Err(message) => {
            eprintln!("pvla plugin check: {message}");
            return ExitCode::from(2);
        }
    };
    let report = if args.in_process {
        println!(
            "pvla plugin check {} (in process)",
            options.plugin.display()
        );
        let timeout = Duration::from_secs(args.timeout_s);
        pvla_conformance::run_suite(&options, |case| {
            run_case_in_process(case, &options, timeout)
        })
    } else {
        let program = match std::env::current_exe() {
            Ok(program) => program,
            Err(e) => {
                eprintln!(
                    "pvla plugin check: cannot find the pvla executable to isolate cases: {e}"
                );
                return ExitCode::from(2);
            }
        };
        let mut child_args: Vec<std::ffi::OsString> = vec!["plugin".into(), "run-case".into()];
        child_args.extend(args.target.to_args());
        let runner = SubprocessRunner {
            program,
            args: child_args,
            timeout: Duration::from_secs(args.timeout_s),
        };
        println!(
            "pvla plugin check {} (each case in its own process)",
            options.plugin.display()
        );
        pvla_conformance::run_suite(&options, |case| runner.run(case))
    };
    print_report(&report)
}

fn check_remote(args: CheckRemoteArgs) -> ExitCode {
    let opened = pvla_remote::check_world_key(&args.key)
        .map_err(|e| e.to_string())
        .and_then(|()| args.transport.settings())
        .and_then(|settings| {
            pvla_remote::BlockingTransport::open(&settings)
                .map_err(|e| format!("cannot open the transport: {e}"))
        });
    let transport = match opened {
        Ok(transport) => std::sync::Arc::new(transport),
        Err(message) => {
            eprintln!("pvla plugin check-remote: {message}");
            return ExitCode::from(2);
        }
    };
    println!(
        "pvla plugin check-remote {} over {} (calls time out after {} ms)",
        args.key,
        transport.backend(),
        args.timeout_ms
    );
    let report = pvla_conformance::run_remote_world_suite(
        &args.key,
        &transport,
        Duration::from_millis(args.timeout_ms),
    );
    print_report(&report)
}

/// The table, the counts, and success when no case failed.
fn print_report(report: &pvla_conformance::ConformanceReport) -> ExitCode {
    print!("{}", report.table());
    println!(
        "{} cases, {} passed, {} skipped, {} failed",
        report.results.len(),
        report.count(Verdict::Pass),
        report.count(Verdict::Skip),
        report.failures()
    );
    if report.passed() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// One case in this process, under a watchdog: the case's name goes to
/// stderr first, so that a case that crashes the process is named, and a
/// case that outlives `timeout` is reported and the process exits (a hung
/// call cannot be cancelled from outside it).
fn run_case_in_process(case: Case, options: &ConformanceOptions, timeout: Duration) -> CaseResult {
    eprintln!("case {} ...", case.name());
    let (done, finished) = std::sync::mpsc::channel::<()>();
    let watchdog = std::thread::spawn(move || {
        if let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = finished.recv_timeout(timeout) {
            println!(
                "{:<32} FAIL  timed out after {} s in process (--timeout-s); stopping the check",
                case.name(),
                timeout.as_secs()
            );
            std::process::exit(1);
        }
    });
    let result = pvla_conformance::run_case(case, options);
    // The watchdog ends either way; a send error means it already fired.
    let _ = done.send(());
    let _ = watchdog.join();
    result
}

fn run_case(args: RunCaseArgs) -> ExitCode {
    let (case, options) = match (Case::from_name(&args.case), args.target.options()) {
        (Ok(case), Ok(options)) => (case, options),
        (Err(e), _) => {
            eprintln!("pvla plugin run-case: {e}");
            return ExitCode::from(2);
        }
        (_, Err(message)) => {
            eprintln!("pvla plugin run-case: {message}");
            return ExitCode::from(2);
        }
    };
    let result: CaseResult = pvla_conformance::run_case(case, &options);
    match serde_json::to_string(&result) {
        Ok(line) => {
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla plugin run-case: cannot encode the result: {e}");
            ExitCode::from(2)
        }
    }
}
