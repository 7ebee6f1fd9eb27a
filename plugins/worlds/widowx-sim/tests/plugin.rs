//! The simulator as a world three ways: built in, as a C ABI plugin
//! (`libpvla_widowx_sim.so`) and served over Zenoh. The plugin passes the
//! world conformance suite, and the same episode driven by the built-in
//! planner executor gives bit-identical robot states and the same judgement
//! through every path (the physics is deterministic).
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;
use pvla_test_support::{free_port, zenoh_loopback as zenoh};

use std::path::Path;
use std::time::{Duration, Instant};

use pvla_conformance::{Case, ConformanceOptions, PluginKind};
use pvla_contracts::Pipeline;
use pvla_execution::{ExecutionError, World};
use pvla_interface::EpisodeSpec;
use pvla_motion_planner::{MotionPlanner, PlannerConfig};
use pvla_plugin_host::PluginWorld;
use pvla_remote::{BlockingTransport, RemoteWorld, serve_world};
use pvla_runner::episode::EpisodeRun;
use pvla_runner::{EpisodeRunner, PlannedEpisode, RecordedTargets, SlotReader};
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use serde_json::json;

/// Small observations: rendering is not what is under test.
fn config() -> serde_json::Value {
    json!({"width": 320, "height": 240})
}

fn builtin() -> WidowXWorld {
    WidowXWorld::new(SimConfig::from_json(&config()).unwrap()).unwrap()
}

fn episode() -> EpisodeSpec {
    EpisodeSpec {
        task: "carrot_on_plate".into(),
        episode: 5,
        seed: None,
    }
}

#[test]
fn the_sim_plugin_passes_world_conformance() {
    let plugin = support::build_rust_plugin("pvla-widowx-sim");
    assert_eq!(
        pvla_conformance::exported_kinds(&plugin).unwrap(),
        [PluginKind::World]
    );
    let options = ConformanceOptions {
        episode: episode(),
        ..ConformanceOptions::new(plugin, config())
    };
    let report = options.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::of(PluginKind::World).len());
}

/// One oracle episode through `world`, run by the runner with the main
/// job's pipeline and the built-in planner executor, on the ground-truth
/// targets of a reference built-in world, so every path gets the same ones.
fn oracle_episode(world: Box<dyn World>) -> EpisodeRun {
    let line = oracle::targets_line(&mut builtin(), &episode()).unwrap();
    let targets = RecordedTargets::parse(Path::new("oracle"), &line).unwrap();
    let pipeline =
        Pipeline::load(support::workspace_root().join("examples/bridge_widowx.toml")).unwrap();
    let planner = MotionPlanner::new(PlannerConfig::default()).unwrap();
    let planned = PlannedEpisode {
        task: episode().task,
        episode: episode().episode,
        seed: None,
    };
    EpisodeRunner::new(
        &pipeline,
        SlotReader::Recorded(&targets),
        world,
        Box::new(planner),
    )
    .unwrap()
    .run(&planned)
    .unwrap()
}

/// What must agree between two paths: everything but wall-clock timings.
fn assert_same(a: &EpisodeRun, b: &EpisodeRun, what: &str) {
    assert_eq!(
        a.robot_states, b.robot_states,
        "{what}: robot states differ"
    );
    let (a, b) = (&a.record, &b.record);
    assert_eq!(a.success, b.success, "{what}");
    assert_eq!(a.failure, b.failure, "{what}");
    assert_eq!(a.executor_calls, b.executor_calls, "{what}");
    let statuses = |r: &pvla_runner::EpisodeRecord| -> Vec<(String, String)> {
        r.plans
            .iter()
            .map(|p| (p.segment.clone(), p.status.clone()))
            .collect()
    };
    assert_eq!(statuses(a), statuses(b), "{what}");
}

#[test]
fn the_sim_plugin_runs_the_same_episode_as_the_builtin() {
    let plugin = support::build_rust_plugin("pvla-widowx-sim");
    let loaded = PluginWorld::open(&plugin, None, &config()).unwrap();
    assert_eq!(loaded.describe(), builtin().describe());
    let direct = oracle_episode(Box::new(builtin()));
    assert!(direct.record.success, "{:?}", direct.record.failure);
    let commands = direct.robot_states.len() - 1;
    assert!(commands >= 8, "{commands} commands");
    assert_same(&direct, &oracle_episode(Box::new(loaded)), "plugin");
}

#[test]
fn the_sim_over_zenoh_runs_the_same_episode_as_in_process() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let server = BlockingTransport::open(&zenoh(vec![endpoint.clone()], vec![])).unwrap();
    let _served = serve_world(Box::new(builtin()), &server, "pvla/world/sim").unwrap();
    let client = zenoh(vec![], vec![endpoint]);
    let deadline = Instant::now() + Duration::from_secs(10);
    let remote = loop {
        match RemoteWorld::connect("pvla/world/sim", &client, Duration::from_secs(30)) {
            Ok(w) => break w,
            Err(e @ ExecutionError::Unreachable { .. }) if Instant::now() < deadline => {
                eprintln!("not yet: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("never connected: {e}"),
        }
    };
    let direct = oracle_episode(Box::new(builtin()));
    assert!(direct.record.success, "{:?}", direct.record.failure);
    assert_same(&direct, &oracle_episode(Box::new(remote)), "zenoh");
}
