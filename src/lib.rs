//! Pointing-VLA: typed spatial grounding for robot manipulation.
//!
//! This root crate re-exports the workspace's crates so that cross-crate
//! tests (`tests/`) and benchmarks (`benches/`) have one import point.

pub use pvla_backbone as backbone;
pub use pvla_conformance as conformance;
pub use pvla_contracts as contracts;
pub use pvla_execution as execution;
pub use pvla_geometry as geometry;
pub use pvla_grounding as grounding;
pub use pvla_motion as motion;
pub use pvla_plugin_host as plugin_host;
pub use pvla_remote as remote;
pub use pvla_runner as runner;
pub use pvla_training as training;
pub use pvla_transport as transport;
