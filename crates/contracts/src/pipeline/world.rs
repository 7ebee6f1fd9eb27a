//! `[world]`: where observations come from and commands go.

use super::component::{self, COMPONENT_KEYS, ComponentSource};
use crate::document::Node;
use crate::reader::{Result, TableReader};
use crate::source::Located;

pub(super) const TABLE: &str = "[world]";
pub(super) const KEYS: &[&str] = &COMPONENT_KEYS;

/// `[world]`: where observations come from and commands go. Absent: the
/// embedded WidowX simulator (`builtin = "widowx-sim"`).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    pub source: ComponentSource,
    /// The free `config` table, passed to the world as JSON (`{}` when absent).
    pub config: serde_json::Value,
}

/// The world a pipeline without `[world]` runs against.
pub const DEFAULT_WORLD: &str = "widowx-sim";

impl WorldConfig {
    /// The world of a pipeline without `[world]`, located at the top of
    /// `root`, the file that left it out.
    pub(super) fn default_for(root: &Node) -> WorldConfig {
        WorldConfig {
            source: ComponentSource::Builtin {
                name: Located::new(DEFAULT_WORLD.to_string(), root.at.narrowed(0..0)),
            },
            config: serde_json::Value::Object(Default::default()),
        }
    }
}

pub(super) fn read(node: &Node) -> Result<WorldConfig> {
    let t = TableReader::new(node, TABLE, KEYS)?;
    let (source, config) = component::read(node, &t, "world", component::REMOTE_WORLD_PREFIX)?;
    Ok(WorldConfig { source, config })
}
