//! The pipeline file: its schema, and loading it into a validated [`Pipeline`].
//!
//! A pipeline is one TOML file, optionally composed from others with
//! `extends`. Every key not listed is an error at the key; a value of the
//! wrong type is an error at the value. The reference of every table and
//! key (type, default, meaning) is `docs/pipeline.md`, which
//! `tests/pipeline_docs.rs` holds to this reader; [`schema::tables`] lists
//! the keys each table takes, the one list the reader, `pvla check` and
//! that test use.
//!
//! One file per section, each with its type and its reader:
//!
//! | file | section | type |
//! |---|---|---|
//! | `backbone.rs` | `[backbone]` | [`BackboneSection`] |
//! | `heads.rs` | `[heads.<name>]` | [`Head`] (the kinds are `crate::heads`) |
//! | `contract.rs` | `[contract]`, `[contract.slots.<name>]` | [`Contract`], [`Slot`], [`SlotLift`] |
//! | `camera.rs` | `[camera]`, `[camera.robot_from_camera]`, `[camera.depth]` | [`CameraSetup`] |
//! | `component.rs` | what `[world]` and `[executor]` share: where the component comes from, its free `config` | [`ComponentSource`] |
//! | `world.rs` | `[world]` | [`WorldConfig`] |
//! | `executor.rs` | `[executor]` | [`ExecutorConfig`] |
//! | `grasp.rs` | `[grasp]` | [`GraspOptions`] over its defaults, [`ReleaseOver`]; the key table [`GRASP_NUMBERS`] |
//! | `transport.rs` | `[transport]`, `[transport.zenoh]`, `[transport.lcm]` | [`TransportSection`] |
//! | `run.rs` | `[run]` | [`RunConfig`] |
//! | `schema.rs` | every table's keys | [`schema::TableKeys`] |
//!
//! **Composition.** `extends = "base.toml"` (relative to the file that says
//! it) loads the base first and overlays the file on it: tables merge key by
//! key, other values (arrays too) are replaced. Where the two choose
//! different variants of a table (another head or transport `kind`, another
//! depth `policy`, another executor source, a preset camera against an
//! explicit one) the file's table replaces the base's whole, so an ablation
//! that turns an OFG head into an attention head writes only
//! `[heads.pick] kind = "attention"`. Chains are allowed; a cycle is an error
//! naming the chain. Every value keeps the file it was written in, so an
//! error points into the right file of the chain.
//!
//! **Paths** are relative to the file that wrote them.
//!
//! **Later checks.** Every check that needs only the file happens here;
//! values that a later stage validates against something the file cannot
//! know (the built-in executors linked into a binary, a plugin on disk, the
//! task keys an executor offers) are kept [`Located`], so that stage reports
//! them at their place in the file, e.g.
//! [`ContractsError::at`]`(&name.at, "unknown built-in executor")`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::document::{self, Node, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::heads::Head;
use crate::reader::{Result, TableReader};
use crate::source::Located;
use pvla_geometry::GraspOptions;

mod backbone;
pub mod camera;
mod component;
mod contract;
mod executor;
mod grasp;
mod heads;
mod run;
pub mod schema;
mod transport;
mod world;

#[cfg(test)]
mod tests;

pub use backbone::BackboneSection;
pub use camera::CameraSetup;
pub use component::{
    ComponentSource, DEFAULT_REMOTE_TIMEOUT_MS, REMOTE_EXECUTOR_PREFIX, REMOTE_WORLD_PREFIX,
};
pub use contract::{Contract, Slot, SlotLift};
pub use executor::{DEFAULT_MAX_CALLS, ExecutorConfig};
pub use grasp::{GRASP_NUMBERS, GraspNumber, RELEASE_OVER, ReleaseOver};
pub use run::RunConfig;
pub use transport::TransportSection;
pub use world::{DEFAULT_WORLD, WorldConfig};

/// A validated pipeline.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file that was loaded (the last link of its `extends` chain).
    pub path: PathBuf,
    /// What the pipeline runs, as a sha256 of its merged values without
    /// `[run] output` (shards of one run share it; `pvla merge` checks it).
    pub fingerprint: String,
    pub backbone: BackboneSection,
    pub heads: BTreeMap<String, Head>,
    pub contract: Contract,
    pub camera: CameraSetup,
    pub world: WorldConfig,
    pub executor: ExecutorConfig,
    pub transport: TransportSection,
    pub run: RunConfig,
    /// The grasp from perception's options: `[grasp]` over the defaults.
    pub grasp: GraspOptions,
    /// What the release puts over the PLACE point (`[grasp] release_over`).
    pub release_over: ReleaseOver,
}

/// The sections a pipeline needs (its `extends` chain may provide them).
const REQUIRED_SECTIONS: [&str; 6] = ["backbone", "heads", "contract", "camera", "executor", "run"];

impl Pipeline {
    /// Load `path` (and every file it extends) and validate it.
    pub fn load(path: impl AsRef<Path>) -> std::result::Result<Pipeline, ContractsError> {
        let path = path.as_ref();
        let root = document::load(path)?;
        Pipeline::from_document(path, &root)
    }

    fn from_document(path: &Path, root: &Node) -> Result<Pipeline> {
        let top = TableReader::new(root, schema::TOP_LEVEL, schema::TOP_LEVEL_KEYS)?;
        let section = |key: &str| {
            top.get(key).ok_or_else(|| {
                ContractsError::from(
                    PipelineDiagnostic::new(
                        root.at.narrowed(0..0),
                        format!("missing [{key}] section"),
                    )
                    .with_label("in this pipeline")
                    .with_help(format!(
                        "a pipeline needs [{}] (its `extends` chain may provide them)",
                        REQUIRED_SECTIONS.join("], [")
                    )),
                )
            })
        };
        let backbone = backbone::read(section("backbone")?)?;
        let heads = heads::read(section("heads")?)?;
        let contract = contract::read(section("contract")?, &heads)?;
        let camera = camera::read(section("camera")?)?;
        let executor = executor::read(section("executor")?)?;
        let world = match top.get("world") {
            Some(node) => world::read(node)?,
            None => WorldConfig::default_for(root),
        };
        let transport = match top.get("transport") {
            Some(node) => transport::read(node)?,
            None => TransportSection::Local,
        };
        for (what, source) in [("executor", &executor.source), ("world", &world.source)] {
            if let (ComponentSource::Remote { key, .. }, TransportSection::Local) =
                (source, &transport)
            {
                return Err(PipelineDiagnostic::new(
                    key.at.clone(),
                    format!(
                        "remote {what} `{}` needs a transport, but [transport] is local",
                        key.value
                    ),
                )
                .with_help("set [transport] kind = \"zenoh\" or \"lcm\"")
                .into());
            }
        }
        let run = run::read(section("run")?)?;
        let (grasp, release_over) = match top.get("grasp") {
            Some(node) => grasp::read(node)?,
            None => (GraspOptions::default(), ReleaseOver::default()),
        };
        Ok(Pipeline {
            path: path.to_path_buf(),
            fingerprint: document::fingerprint(root),
            backbone,
            heads,
            contract,
            camera,
            world,
            executor,
            transport,
            run,
            grasp,
            release_over,
        })
    }
}

fn read_kind(t: &TableReader<'_>, kinds: &[&str]) -> Result<Located<String>> {
    let kind = t.string("kind")?;
    if !kinds.contains(&kind.value.as_str()) {
        return Err(unknown_kind(&kind, &t.name, kinds));
    }
    Ok(kind)
}

fn unknown_kind(kind: &Located<String>, section: &str, kinds: &[&str]) -> ContractsError {
    PipelineDiagnostic::new(
        kind.at.clone(),
        format!("unknown kind `{}` in {section}", kind.value),
    )
    .with_label("unknown kind")
    .with_help(format!("known kinds: {}", kinds.join(", ")))
    .into()
}

/// Peek at `kind` so the table's allowed keys can depend on it.
fn kind_of(node: &Node) -> Option<&str> {
    match &node.value {
        Value::Table(t) => match t.entries.get("kind").map(|e| &e.node.value) {
            Some(Value::String(s)) => Some(s),
            _ => None,
        },
        _ => None,
    }
}
