//! `pvla serve-executor`: hosts one executor in this process and answers
//! its `describe`, `reset` and `execute` requests on a transport key, so a
//! pipeline's `[executor] remote = "pvla/executor/<name>"` can reach it
//! from another process or machine (protocol: `pvla_executors::remote`).
//!
//! It prints one `serving ...` line on stdout once its services are
//! declared, then one line on stderr per request, and serves until killed.
//! An executor error is answered as an error reply; the server goes on.

use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use pvla_executors::remote::{BlockingTransport, ExecutorServer, TransportConfig};
use pvla_executors::{Executor, ExecutorError, PluginExecutor};
use pvla_transport::{Backend, LcmConfig, ZenohConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A built-in executor's name, or the path of a plugin shared library
    /// (anything with a `/` or ending in `.so`, `.dylib`, `.dll`).
    #[arg(long)]
    executor: String,
    /// The executor's config, as a JSON object (what a pipeline's
    /// `[executor] config` table would be).
    #[arg(long, default_value = "{}")]
    config: String,
    /// Refuse a plugin file unless its sha256 is this (64 hex digits).
    #[arg(long)]
    sha256: Option<String>,
    /// The transport to serve on.
    #[arg(long, value_enum, default_value = "zenoh")]
    transport: TransportKind,
    /// The key to serve under: `pvla/executor/<name>`.
    #[arg(long)]
    key: String,
    /// Zenoh endpoints to listen on (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints of peers to connect to (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// LCM provider URL, with `--transport lcm`.
    #[arg(long)]
    lcm_url: Option<String>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum TransportKind {
    Zenoh,
    Lcm,
}

pub fn run(args: Args) -> ExitCode {
    match serve(args) {
        Ok(never) => match never {},
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn serve(args: Args) -> Result<std::convert::Infallible, String> {
    pvla_executors::remote::check_key(&args.key).map_err(|e| format!("--key: {e}"))?;
    let config: serde_json::Value = serde_json::from_str(&args.config)
        .map_err(|e| format!("--config {:?} is not JSON: {e}", args.config))?;
    if !config.is_object() {
        return Err(format!("--config must be a JSON object, got {config}"));
    }
    let settings = transport_settings(&args)?;
    let executor = create(&args.executor, args.sha256.as_deref(), &config)
        .map_err(|e| format!("--executor {}: {e}", args.executor))?;
    let executor = Box::new(Logged {
        inner: executor,
        calls: AtomicU64::new(0),
    });
    let transport = Arc::new(
        BlockingTransport::open(&settings)
            .map_err(|e| format!("cannot open the transport: {e}"))?,
    );
    let server =
        ExecutorServer::serve(&transport, &args.key, executor).map_err(|e| e.to_string())?;
    let d = server.description();
    println!(
        "serving {} {} on {} over {} (describe, reset, execute)",
        d.name,
        d.version,
        server.key(),
        transport.backend()
    );
    // The services answer on their own threads until the process ends.
    loop {
        std::thread::park();
    }
}

fn transport_settings(args: &Args) -> Result<TransportConfig, String> {
    match args.transport {
        TransportKind::Zenoh => {
            if args.lcm_url.is_some() {
                return Err("--lcm-url applies only to --transport lcm".to_string());
            }
            Ok(TransportConfig {
                kind: Backend::Zenoh,
                zenoh: ZenohConfig {
                    listen: args.listen.clone(),
                    connect: args.connect.clone(),
                    config_file: None,
                    multicast_scouting: false,
                },
                lcm: LcmConfig::default(),
            })
        }
        TransportKind::Lcm => {
            if !args.listen.is_empty() || !args.connect.is_empty() {
                return Err("--listen and --connect apply only to --transport zenoh".to_string());
            }
            Ok(TransportConfig {
                kind: Backend::Lcm,
                zenoh: ZenohConfig::default(),
                lcm: args
                    .lcm_url
                    .clone()
                    .map(|url| LcmConfig { url })
                    .unwrap_or_default(),
            })
        }
    }
}

/// A plugin file when `executor` looks like a path, else a built-in.
fn create(
    executor: &str,
    sha256: Option<&str>,
    config: &serde_json::Value,
) -> Result<Box<dyn Executor>, ExecutorError> {
    let is_path = executor.contains('/')
        || Path::new(executor)
            .extension()
            .is_some_and(|e| e == "so" || e == "dylib" || e == "dll");
    if is_path {
        Ok(Box::new(PluginExecutor::open(
            Path::new(executor),
            sha256,
            config,
        )?))
    } else if sha256.is_some() {
        Err(ExecutorError::InvalidConfig(
            "--sha256 applies only to a plugin file".to_string(),
        ))
    } else {
        pvla_executors::create_builtin(executor, config)
    }
}

/// The hosted executor, with one stderr line per call (so an operator, or
/// a test, sees a request arrive before its reply).
struct Logged {
    inner: Box<dyn Executor>,
    calls: AtomicU64,
}

impl Logged {
    fn log(&self, call: &str) {
        let n = self.calls.fetch_add(1, Ordering::Relaxed) + 1;
        eprintln!("request {n}: {call}");
    }
}

impl Executor for Logged {
    fn describe(&self) -> pvla_contracts::ExecutorDescription {
        self.inner.describe()
    }

    fn reset(
        &mut self,
        episode: &pvla_contracts::EpisodeSpec,
    ) -> Result<pvla_contracts::EpisodeStart, ExecutorError> {
        self.log(&format!("reset {} #{}", episode.task, episode.episode));
        self.inner.reset(episode)
    }

    fn execute(
        &mut self,
        request: &pvla_contracts::ExecuteRequest,
    ) -> Result<pvla_contracts::ExecuteOutcome, ExecutorError> {
        self.log(&format!("execute ({} targets)", request.targets.len()));
        self.inner.execute(request)
    }
}
