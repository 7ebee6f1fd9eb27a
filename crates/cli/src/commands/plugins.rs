//! `pvla plugins [--pipeline FILE]`: the executors this binary can use, with
//! what each says about itself (`describe`).
//!
//! Built-ins are listed from the `inventory` registry; with `--pipeline`,
//! the pipeline is loaded and checked (`pvla_contracts::Pipeline`) and the
//! executor its `[executor]` names is created with its `config` and
//! described too: a built-in, a plugin file (its pinned sha256 checked), or
//! a remote key, reached over the pipeline's `[transport]` within its
//! `timeout_ms`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pvla_contracts::{ComponentSource, ExecutorDescription, Pipeline};
use pvla_execution::Executor;
use pvla_plugin_host::PluginLibrary;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A pipeline file whose `[executor]` to load and describe as well.
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
}

pub fn run(args: Args) -> ExitCode {
    println!("built-in executors:");
    let names = pvla_execution::builtin_names();
    if names.is_empty() {
        println!("  (none linked into this binary)");
    }
    for name in names {
        // A built-in may need config to be created at all; say so rather
        // than guess one.
        match pvla_execution::create_builtin(name, &serde_json::json!({})) {
            Ok(executor) => println!("  {name}: {}", summary(&executor.describe())),
            Err(e) => println!("  {name}: (describe needs a config: {e})"),
        }
    }
    let Some(pipeline) = args.pipeline else {
        return ExitCode::SUCCESS;
    };
    println!("executor of {}:", pipeline.display());
    match describe_pipeline_executor(&pipeline) {
        Ok(line) => {
            println!("  {line}");
            ExitCode::SUCCESS
        }
        Err(message) => {
            println!("  error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn summary(d: &ExecutorDescription) -> String {
    let slots: Vec<String> = d
        .slots
        .iter()
        .map(|s| format!("{}:{}", s.slot, s.kind))
        .collect();
    let capabilities = if d.capabilities.is_empty() {
        "none".to_string()
    } else {
        d.capabilities.join(", ")
    };
    format!(
        "{} {}; slots {}; capabilities {capabilities}",
        d.name,
        d.version,
        slots.join(", ")
    )
}

fn describe_pipeline_executor(path: &Path) -> Result<String, String> {
    let pipeline = Pipeline::load(path).map_err(|e| match e.location() {
        Some(at) => format!("{at}: {e}"),
        None => e.to_string(),
    })?;
    let config = &pipeline.executor.config;
    match &pipeline.executor.source {
        ComponentSource::Builtin { name } => {
            let executor = pvla_execution::create_builtin(&name.value, config)
                .map_err(|e| format!("{}: {e}", name.at))?;
            Ok(format!(
                "built-in {}: {}",
                name.value,
                summary(&executor.describe())
            ))
        }
        ComponentSource::Plugin { path, sha256 } => {
            let library =
                PluginLibrary::load(&path.value, sha256.as_ref().map(|s| s.value.as_str()))
                    .map_err(|e| format!("{}: {e}", path.at))?;
            let executor = library
                .create(config)
                .map_err(|e| format!("{}: {e}", path.at))?;
            Ok(format!(
                "plugin {} (ABI {}, sha256 {}): {}",
                library.path().display(),
                library.abi_version(),
                library.sha256(),
                summary(&executor.describe())
            ))
        }
        ComponentSource::Remote { key, timeout_ms } => {
            let executor = pvla_runner::episode::open_remote_executor(&pipeline)
                .map_err(|e| format!("{}: {e}", key.at))?;
            Ok(format!(
                "remote {} over {} (timeout {timeout_ms} ms): {}",
                key.value,
                pipeline.transport.kind(),
                summary(&executor.describe())
            ))
        }
    }
}
