//! The Cartesian planner built as a C ABI plugin
//! (`libpvla_cartesian_planner.so`, `--features plugin`) passes the executor conformance suite
//! and describes itself through the ABI as the built-in does.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use pvla_cartesian_planner::CartesianPlanner;
use pvla_conformance::{Case, ConformanceOptions, PluginKind};
use pvla_execution::{Executor, FromConfig};
use pvla_plugin_host::PluginExecutor;
use serde_json::json;

#[test]
fn the_cartesian_planner_plugin_passes_executor_conformance() {
    let plugin = support::build_rust_plugin_with("pvla-cartesian-planner", &["plugin"]);
    assert_eq!(
        pvla_conformance::exported_kinds(&plugin).unwrap(),
        [PluginKind::Executor]
    );
    // The conformance robot's tool points z down and x forward.
    let config = json!({"approach_axis": [0, 0, 1], "closing_axis": [0, 1, 0]});
    let options = ConformanceOptions::new(plugin.clone(), config.clone());
    let report = options.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::of(PluginKind::Executor).len());
    let loaded = PluginExecutor::open(&plugin, None, &config).unwrap();
    let builtin = CartesianPlanner::from_config(&config).unwrap();
    assert_eq!(loaded.describe(), builtin.describe());
}
