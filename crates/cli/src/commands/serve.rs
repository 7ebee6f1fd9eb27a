//! `pvla serve-executor` and `pvla serve-world`: host one executor (or one
//! world) in this process and answer its calls on a transport key, so a
//! pipeline's `[executor] remote = "pvla/executor/<name>"` (or `[world]
//! remote = "pvla/world/<name>"`) reaches it from another process or
//! machine (protocol: `pvla_remote`).
//!
//! It prints one `serving ...` line on stdout once its services are
//! declared, then one line on stderr per call, and serves until killed. An
//! error of the hosted component is answered as an error reply; the server
//! goes on.

use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;

use pvla_execution::{ExecutionError, Executor, World};
use pvla_plugin_host::{PluginExecutor, PluginWorld};
use pvla_remote::{BlockingTransport, ExecutorServer, TransportConfig, serve_world};
use pvla_transport::{Backend, LcmConfig, ZenohConfig};

/// `pvla serve-executor`.
#[derive(Debug, clap::Args)]
pub struct ExecutorArgs {
    /// A built-in executor's name, or the path of a plugin shared library
    /// (anything with a `/` or ending in `.so`, `.dylib`, `.dll`).
    #[arg(long)]
    executor: String,
    #[command(flatten)]
    common: Common,
}

/// `pvla serve-world`.
#[derive(Debug, clap::Args)]
pub struct WorldArgs {
    /// A built-in world's name, or the path of a world plugin library.
    #[arg(long)]
    world: String,
    #[command(flatten)]
    common: Common,
}

/// What both servers take.
#[derive(Debug, clap::Args)]
struct Common {
    /// The hosted component's config, as a JSON object (what a pipeline's
    /// `[executor] config` or `[world] config` table would be).
    #[arg(long, default_value = "{}")]
    config: String,
    /// Refuse a plugin file unless its sha256 is this (64 hex digits).
    #[arg(long)]
    sha256: Option<String>,
    /// The key to serve under: `pvla/executor/<name>` or `pvla/world/<name>`.
    #[arg(long)]
    key: String,
    #[command(flatten)]
    transport: TransportArgs,
}

/// Which transport to open, and its endpoints (`pvla serve-*`, `pvla plugin
/// check-remote`).
#[derive(Debug, clap::Args)]
pub struct TransportArgs {
    /// The transport to use.
    #[arg(long, value_enum, default_value = "zenoh")]
    transport: TransportKind,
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

pub fn run_executor(args: ExecutorArgs) -> ExitCode {
    exit(serve_executor(args))
}

pub fn run_world(args: WorldArgs) -> ExitCode {
    exit(serve_world_command(args))
}

fn exit(result: Result<std::convert::Infallible, String>) -> ExitCode {
    match result {
        Ok(never) => match never {},
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

/// The config and the opened transport both servers start from.
fn prepare(common: &Common) -> Result<(serde_json::Value, Arc<BlockingTransport>), String> {
    let config: serde_json::Value = serde_json::from_str(&common.config)
        .map_err(|e| format!("--config {:?} is not JSON: {e}", common.config))?;
    if !config.is_object() {
        return Err(format!("--config must be a JSON object, got {config}"));
    }
    let settings = common.transport.settings()?;
    let transport = Arc::new(
        BlockingTransport::open(&settings)
            .map_err(|e| format!("cannot open the transport: {e}"))?,
    );
    Ok((config, transport))
}

fn serve_executor(args: ExecutorArgs) -> Result<std::convert::Infallible, String> {
    let common = &args.common;
    pvla_remote::check_key(&common.key).map_err(|e| format!("--key: {e}"))?;
    let (config, transport) = prepare(common)?;
    let executor = create_executor(&args.executor, common.sha256.as_deref(), &config)
        .map_err(|e| format!("--executor {}: {e}", args.executor))?;
    let server =
        ExecutorServer::serve(&transport, &common.key, executor).map_err(|e| e.to_string())?;
    let d = server.description();
    println!(
        "serving {} {} on {} over {} (describe, reset, execute)",
        d.name,
        d.version,
        server.key(),
        transport.backend()
    );
    park()
}

fn serve_world_command(args: WorldArgs) -> Result<std::convert::Infallible, String> {
    let common = &args.common;
    pvla_remote::check_world_key(&common.key).map_err(|e| format!("--key: {e}"))?;
    let (config, transport) = prepare(common)?;
    let world = create_world(&args.world, common.sha256.as_deref(), &config)
        .map_err(|e| format!("--world {}: {e}", args.world))?;
    let server = serve_world(world, &transport, &common.key).map_err(|e| e.to_string())?;
    let d = server.description();
    println!(
        "serving {} {} on {} over {} (describe, reset, observe, apply, evaluate, collision_boxes, grasp_hint)",
        d.name,
        d.version,
        common.key,
        transport.backend()
    );
    park()
}

/// The services answer on their own threads until the process ends.
fn park() -> ! {
    loop {
        std::thread::park();
    }
}

impl TransportArgs {
    /// The transport settings these flags name.
    pub fn settings(&self) -> Result<TransportConfig, String> {
        let args = self;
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
                    return Err(
                        "--listen and --connect apply only to --transport zenoh".to_string()
                    );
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
}

/// Whether a component name is a plugin file rather than a built-in.
fn is_path(name: &str) -> bool {
    name.contains('/')
        || Path::new(name)
            .extension()
            .is_some_and(|e| e == "so" || e == "dylib" || e == "dll")
}

fn builtin_only(sha256: Option<&str>) -> Result<(), ExecutionError> {
    match sha256 {
        Some(_) => Err(ExecutionError::InvalidConfig(
            "--sha256 applies only to a plugin file".to_string(),
        )),
        None => Ok(()),
    }
}

/// A plugin file when `executor` looks like a path, else a built-in.
fn create_executor(
    executor: &str,
    sha256: Option<&str>,
    config: &serde_json::Value,
) -> Result<Box<dyn Executor>, ExecutionError> {
    if is_path(executor) {
        Ok(Box::new(PluginExecutor::open(
            Path::new(executor),
            sha256,
            config,
        )?))
    } else {
        builtin_only(sha256)?;
        pvla_execution::create_builtin(executor, config)
    }
}

/// A plugin file when `world` looks like a path, else a built-in.
fn create_world(
    world: &str,
    sha256: Option<&str>,
    config: &serde_json::Value,
) -> Result<Box<dyn World>, ExecutionError> {
    if is_path(world) {
        Ok(Box::new(PluginWorld::open(
            Path::new(world),
            sha256,
            config,
        )?))
    } else {
        builtin_only(sha256)?;
        pvla_execution::create_builtin_world(world, config)
    }
}
