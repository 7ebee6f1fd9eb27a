//! `pvla plugins [--pipeline FILE]`: the executors this binary can use, with
//! what each says about itself (`describe`).
//!
//! Built-ins are listed from the `inventory` registry; with `--pipeline`,
//! the executor its `[executor]` table names (a built-in, a plugin file, or
//! a remote key) is created with its `config` and described too.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pvla_contracts::ExecutorDescription;
use pvla_executors::{Executor, PluginLibrary};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A pipeline file whose `[executor]` to load and describe as well.
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
}

pub fn run(args: Args) -> ExitCode {
    println!("built-in executors:");
    let names = pvla_executors::builtin_names();
    if names.is_empty() {
        println!("  (none linked into this binary)");
    }
    for name in names {
        // A built-in may need config to be created at all; say so rather
        // than guess one.
        match pvla_executors::create_builtin(name, &serde_json::json!({})) {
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

fn describe_pipeline_executor(pipeline: &Path) -> Result<String, String> {
    let executor = read_executor_table(pipeline, &mut Vec::new())?;
    let config = match executor.get("config") {
        None => serde_json::json!({}),
        Some(value) => serde_json::to_value(value)
            .map_err(|e| format!("[executor] config cannot be passed on as JSON: {e}"))?,
    };
    let text = |key: &str| -> Result<Option<&str>, String> {
        match executor.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s)),
            Some(other) => Err(format!("[executor] {key} must be a string, got {other}")),
        }
    };
    match (text("builtin")?, text("plugin")?, text("remote")?) {
        (Some(name), None, None) => {
            let executor =
                pvla_executors::create_builtin(name, &config).map_err(|e| e.to_string())?;
            Ok(format!(
                "built-in {name}: {}",
                summary(&executor.describe())
            ))
        }
        (None, Some(path), None) => {
            let library =
                PluginLibrary::load(Path::new(path), text("sha256")?).map_err(|e| e.to_string())?;
            let executor = library.create(&config).map_err(|e| e.to_string())?;
            Ok(format!(
                "plugin {} (ABI {}, sha256 {}): {}",
                library.path().display(),
                library.abi_version(),
                library.sha256(),
                summary(&executor.describe())
            ))
        }
        (None, None, Some(key)) => Ok(format!(
            "remote {key}: reached over the transport when the pipeline runs; not contacted here"
        )),
        _ => Err(format!(
            "[executor] of {} must give exactly one of `builtin`, `plugin` or `remote`",
            pipeline.display()
        )),
    }
}

/// Keys that choose where the executor comes from: a child file naming one
/// replaces the parent's choice rather than adding a second.
const SOURCE_KEYS: [&str; 4] = ["builtin", "plugin", "remote", "sha256"];

/// The `[executor]` table of `path`, with `extends` followed (the child's
/// keys override its parent's) and `plugin` made relative to the file that
/// gives it.
fn read_executor_table(path: &Path, seen: &mut Vec<PathBuf>) -> Result<toml::Table, String> {
    let canonical =
        fs::canonicalize(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    if seen.contains(&canonical) {
        return Err(format!("`extends` cycle through {}", path.display()));
    }
    seen.push(canonical.clone());
    let text = fs::read_to_string(&canonical)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let document: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let dir = canonical.parent().unwrap_or(Path::new("/"));
    let mut executor = match document.get("extends") {
        None => toml::Table::new(),
        Some(toml::Value::String(parent)) => read_executor_table(&dir.join(parent), seen)?,
        Some(other) => {
            return Err(format!(
                "{}: `extends` must be a file name, got {other}",
                path.display()
            ));
        }
    };
    match document.get("executor") {
        None => {}
        Some(toml::Value::Table(own)) => {
            if own.keys().any(|k| SOURCE_KEYS.contains(&k.as_str())) {
                executor.retain(|k, _| !SOURCE_KEYS.contains(&k));
            }
            for (key, value) in own {
                let value = match (key.as_str(), value) {
                    ("plugin", toml::Value::String(p)) => {
                        toml::Value::String(dir.join(p).to_string_lossy().into_owned())
                    }
                    _ => value.clone(),
                };
                executor.insert(key.clone(), value);
            }
        }
        Some(other) => {
            return Err(format!(
                "{}: [executor] must be a table, got {other}",
                path.display()
            ));
        }
    }
    if seen.len() == 1 && executor.is_empty() {
        return Err(format!("{} has no [executor] table", path.display()));
    }
    Ok(executor)
}
