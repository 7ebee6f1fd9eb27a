//! `[executor]`: what turns slot targets into commands, and the episode's
//! bounds on it.

use super::component::{self, COMPONENT_KEYS, ComponentSource};
use crate::document::Node;
use crate::error::ContractsError;
use crate::reader::{self, Result, TableReader};
use pvla_interface::CollisionSource;

pub(super) const TABLE: &str = "[executor]";
/// `[world]`'s keys, and the two only an executor has.
pub(super) fn keys() -> Vec<&'static str> {
    COMPONENT_KEYS
        .iter()
        .copied()
        .chain(["collision", "max_calls"])
        .collect()
}

/// `[executor]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorConfig {
    pub source: ComponentSource,
    /// The free `config` table, passed to the executor as JSON (`{}` when absent).
    pub config: serde_json::Value,
    /// Where the executor's collision world comes from (`collision`,
    /// default `"depth"`: built from the depth image, what a robot has).
    pub collision: CollisionSource,
    /// Executor calls per episode at most (`max_calls`, default 2000).
    pub max_calls: u32,
}

/// Default of `[executor] max_calls`.
pub const DEFAULT_MAX_CALLS: u32 = 2000;

pub(super) fn read(node: &Node) -> Result<ExecutorConfig> {
    let t = TableReader::new(node, TABLE, &keys())?;
    let (source, config) =
        component::read(node, &t, "executor", component::REMOTE_EXECUTOR_PREFIX)?;
    let collision = match t.opt_string("collision")? {
        None => CollisionSource::Depth,
        Some(c) => match c.value.as_str() {
            "depth" => CollisionSource::Depth,
            "simulator" => CollisionSource::Simulator,
            "none" => CollisionSource::None,
            other => {
                return Err(ContractsError::at(
                    &c.at,
                    format!(
                        "`collision` in [executor] must be \"depth\", \"simulator\" or \"none\", got `{other}`"
                    ),
                ));
            }
        },
    };
    let max_calls = match t.get("max_calls") {
        Some(n) => {
            let v = reader::as_integer(n, &t.field("max_calls"))?;
            u32::try_from(v.value)
                .ok()
                .filter(|&c| c > 0)
                .ok_or_else(|| {
                    ContractsError::at(
                        &v.at,
                        format!(
                            "`max_calls` in [executor] must be a positive integer, got {}",
                            v.value
                        ),
                    )
                })?
        }
        None => DEFAULT_MAX_CALLS,
    };
    Ok(ExecutorConfig {
        source,
        config,
        collision,
        max_calls,
    })
}
