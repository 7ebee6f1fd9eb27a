//! Every table of a pipeline file and the keys it takes: the one list the
//! readers enforce (each section's file defines its own), `pvla check`
//! shows and `docs/pipeline.md` documents (`tests/pipeline_docs.rs` holds
//! the page to it).

use super::{backbone, camera, contract, executor, grasp, heads, run, transport, world};
use crate::heads::HeadKind;

/// How messages name the file's top level.
pub const TOP_LEVEL: &str = "the pipeline";
/// The top-level keys: the sections, and `extends` (which the loader takes
/// out before the sections are read).
pub const TOP_LEVEL_KEYS: &[&str] = &[
    "extends",
    "backbone",
    "heads",
    "contract",
    "camera",
    "world",
    "executor",
    "transport",
    "run",
    "grasp",
];

/// One table of a pipeline file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TableKeys {
    /// How messages and the page name it: `[grasp]`, `[heads.<name>]`.
    pub table: &'static str,
    /// For a table whose keys depend on its `kind`: that kind.
    pub kind: Option<&'static str>,
    /// The keys it takes; any other is an error at the key.
    pub keys: Vec<&'static str>,
}

impl TableKeys {
    fn new(table: &'static str, keys: &[&'static str]) -> TableKeys {
        TableKeys {
            table,
            kind: None,
            keys: keys.to_vec(),
        }
    }
}

/// Every table, in the order of the page. `[executor.config]` and
/// `[world.config]` are free tables (passed on as JSON) and not listed.
pub fn tables() -> Vec<TableKeys> {
    let mut tables = vec![
        TableKeys::new(TOP_LEVEL, TOP_LEVEL_KEYS),
        TableKeys::new(backbone::TABLE, backbone::KEYS),
    ];
    tables.extend(HeadKind::ALL.into_iter().map(|kind| TableKeys {
        table: heads::TABLE,
        kind: Some(kind.as_str()),
        keys: heads::keys(Some(kind)).to_vec(),
    }));
    tables.extend([
        TableKeys::new(contract::TABLE, contract::KEYS),
        TableKeys::new(contract::SLOT_TABLE, contract::SLOT_KEYS),
        TableKeys::new(camera::TABLE, camera::KEYS),
        TableKeys::new(camera::POSE_TABLE, camera::POSE_KEYS),
        TableKeys::new(camera::DEPTH_TABLE, camera::DEPTH_KEYS),
        TableKeys::new(world::TABLE, world::KEYS),
        TableKeys::new(executor::TABLE, &executor::keys()),
        TableKeys::new(grasp::TABLE, &grasp::keys()),
        TableKeys::new(transport::TABLE, transport::KEYS),
        TableKeys::new(transport::ZENOH_TABLE, transport::ZENOH_KEYS),
        TableKeys::new(transport::LCM_TABLE, transport::LCM_KEYS),
        TableKeys::new(run::TABLE, run::KEYS),
    ]);
    tables
}
