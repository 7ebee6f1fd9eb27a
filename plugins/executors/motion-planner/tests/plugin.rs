//! The planner executor built as a C ABI plugin
//! (`libpvla_motion_planner.so`) passes the executor conformance suite, and
//! describes itself through the ABI as the built-in does.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use pvla_conformance::{Case, ConformanceOptions, PluginKind};
use pvla_execution::{Executor, FromConfig};
use pvla_motion_planner::MotionPlanner;
use pvla_plugin_host::PluginExecutor;
use serde_json::json;

#[test]
fn the_planner_plugin_passes_executor_conformance() {
    let plugin = support::build_rust_plugin("pvla-motion-planner");
    assert_eq!(
        pvla_conformance::exported_kinds(&plugin).unwrap(),
        [PluginKind::Executor]
    );
    let options = ConformanceOptions::new(plugin.clone(), json!({}));
    let report = options.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::of(PluginKind::Executor).len());
    let loaded = PluginExecutor::open(&plugin, None, &json!({})).unwrap();
    let builtin = MotionPlanner::from_config(&json!({})).unwrap();
    assert_eq!(loaded.describe(), builtin.describe());
}

#[test]
fn bad_configs_are_refused_naming_the_key() {
    let e = MotionPlanner::from_config(&json!({"lift_height": 0.1}))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("unknown key `lift_height`"), "{e}");
    let e = MotionPlanner::from_config(&json!({"lift_height_m": -0.1}))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("lift_height_m") && e.contains("positive"), "{e}");
}
