//! The simulator built as a C ABI plugin (`libpvla_widowx_sim.so`): it
//! passes the conformance suite, and through the ABI it runs the same
//! simulation as the built-in executor.

#[path = "../../../crates/executors/tests/support/mod.rs"]
mod support;

use pvla_contracts::{EpisodeSpec, ExecuteRequest, GeometryKind, SlotTarget};
use pvla_executors::conformance::{self, Case, ConformanceOptions};
use pvla_executors::{Executor, PluginExecutor};
use pvla_widowx_sim::executor::{SimConfig, WidowXSim};
use pvla_widowx_sim::oracle;
use serde_json::json;

/// Small observations: rendering is not what is under test.
fn config() -> serde_json::Value {
    json!({"width": 160, "height": 120})
}

fn episode() -> EpisodeSpec {
    EpisodeSpec {
        task: "carrot_on_plate".into(),
        episode: 0,
        seed: None,
    }
}

#[test]
fn the_sim_plugin_passes_conformance() {
    let plugin = support::build_rust_plugin("pvla-widowx-sim");
    let options = ConformanceOptions {
        plugin,
        sha256: None,
        config: config(),
        episode: episode(),
    };
    let report = conformance::run_suite(&options, |case| conformance::run_case(case, &options));
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::ALL.len());
}

fn point(slot: &str, position: glam::DVec3) -> SlotTarget {
    SlotTarget {
        slot: slot.into(),
        head: "oracle".into(),
        kind: GeometryKind::Point,
        position: position.to_array(),
        orientation_xyzw: None,
        image_point: [0.5, 0.5],
        heatmap: None,
        trajectory: None,
    }
}

#[test]
fn the_sim_plugin_runs_the_same_episode_as_the_builtin() {
    let plugin = support::build_rust_plugin("pvla-widowx-sim");
    let mut loaded = PluginExecutor::open(&plugin, None, &config()).unwrap();
    let mut builtin = WidowXSim::new(SimConfig::from_json(&config()).unwrap()).unwrap();
    assert_eq!(loaded.describe(), builtin.describe());
    assert!(
        loaded
            .describe()
            .slots
            .iter()
            .all(|s| s.kind == GeometryKind::Point),
        "{:?}",
        loaded.describe()
    );

    let start = loaded.reset(&episode()).unwrap();
    assert_eq!(start.scene, builtin.reset(&episode()).unwrap().scene);
    let truth = oracle::ground_truth(builtin.episode().unwrap());
    let request = ExecuteRequest {
        targets: vec![point("pick", truth.pick), point("place", truth.place)],
        robot: start.observation.as_ref().unwrap().robot.clone(),
        scene: start.scene.clone(),
    };
    let through_abi = loaded.execute(&request).unwrap();
    let direct = builtin.execute(&request).unwrap();
    assert!(through_abi.success, "{through_abi:?}");
    assert_eq!(through_abi.success, direct.success);
    assert_eq!(
        through_abi.trajectory.as_ref().map(|t| t.positions.len()),
        direct.trajectory.as_ref().map(|t| t.positions.len())
    );

    // A target that the arm cannot reach fails as a task outcome, not an error.
    let mut far = request.clone();
    far.targets[1].position = [3.0, 0.0, 0.1];
    loaded.reset(&episode()).unwrap();
    let outcome = loaded.execute(&far).unwrap();
    assert!(!outcome.success);
    assert!(outcome.failure.is_some(), "{outcome:?}");
}
