//! `[run]`: which tasks, how many episodes, which layouts, and where the
//! records go.

use std::path::PathBuf;

use crate::document::Node;
use crate::error::ContractsError;
use crate::reader::{Result, TableReader, string_array};
use crate::source::Located;
use pvla_interface::MAX_JSON_SAFE_SEED;

pub(super) const TABLE: &str = "[run]";
pub(super) const KEYS: &[&str] = &["tasks", "suite", "episodes", "seed", "workers", "output"];

/// `[run]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Task keys; the world checks them. Empty when `suite` names them.
    pub tasks: Vec<Located<String>>,
    /// One of the world's suites (`WorldDescription::suites`): its tasks
    /// replace `tasks`.
    pub suite: Option<Located<String>>,
    /// Episodes per task.
    pub episodes: u32,
    /// Randomized layouts drawn from this seed; `None`: the executor's
    /// canonical layouts.
    pub seed: Option<u64>,
    /// Episodes in flight at once, each worker with its own world and
    /// executor (`pvla run --workers` overrides it).
    pub workers: u32,
    pub output: Located<PathBuf>,
}

pub(super) fn read(node: &Node) -> Result<RunConfig> {
    let t = TableReader::new(node, TABLE, KEYS)?;
    let suite = t.opt_string("suite")?;
    if let Some(name) = &suite
        && name.value.trim().is_empty()
    {
        return Err(ContractsError::at(&name.at, "`suite` in [run] is empty"));
    }
    let tasks = if suite.is_some() && !t.has("tasks") {
        Vec::new()
    } else {
        let (items, tasks_at) = t.array("tasks")?;
        let tasks = string_array(items, &t.field("tasks"))?;
        if tasks.is_empty() {
            return Err(ContractsError::at(tasks_at, "`tasks` in [run] is empty"));
        }
        tasks
    };
    for (i, task) in tasks.iter().enumerate() {
        if task.value.trim().is_empty() {
            return Err(ContractsError::at(
                &task.at,
                "a task key in [run] must not be empty",
            ));
        }
        if tasks[..i].iter().any(|t| t.value == task.value) {
            return Err(ContractsError::at(
                &task.at,
                format!("task `{}` is listed twice in [run]", task.value),
            ));
        }
    }
    let episodes = t.u32("episodes")?;
    if episodes.value == 0 {
        return Err(ContractsError::at(
            &episodes.at,
            "`episodes` in [run] must be at least 1",
        ));
    }
    let seed = if t.has("seed") {
        let seed = t.integer("seed")?;
        match u64::try_from(seed.value) {
            Ok(s) if s <= MAX_JSON_SAFE_SEED => Some(s),
            _ => {
                return Err(ContractsError::at(
                    &seed.at,
                    format!(
                        "`seed` in [run] must be in 0..={MAX_JSON_SAFE_SEED} (2^53 - 1, exact \
                         in JSON readers that parse numbers as doubles), got {}",
                        seed.value
                    ),
                ));
            }
        }
    } else {
        None
    };
    let workers = match t.opt_u32("workers")? {
        None => 1,
        Some(w) if w.value == 0 => {
            return Err(ContractsError::at(
                &w.at,
                "`workers` in [run] must be at least 1",
            ));
        }
        Some(w) => w.value,
    };
    Ok(RunConfig {
        tasks,
        suite,
        episodes: episodes.value,
        seed,
        workers,
        output: t.path("output")?,
    })
}
