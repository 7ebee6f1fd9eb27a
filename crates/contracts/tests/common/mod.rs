//! The valid pipeline the integration tests extend, and the loader of a
//! child file that extends it.

use pvla_contracts::{ContractsError, Pipeline};

/// A valid pipeline (`tests/fixtures/valid_pipeline.toml`).
pub const BASE: &str = include_str!("../fixtures/valid_pipeline.toml");

/// Loads `child` (TOML, without an `extends` line) as a file that extends
/// [`BASE`], both written to a fresh directory.
pub fn load_child(child: &str) -> Result<Pipeline, ContractsError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("base.toml"), BASE).unwrap();
    let path = dir.path().join("child.toml");
    std::fs::write(&path, format!("extends = \"base.toml\"\n{child}")).unwrap();
    Pipeline::load(&path)
}
