//! The simulator as a world three ways: built in, as a C ABI plugin
//! (`libpvla_widowx_sim.so`) and served over Zenoh. The plugin passes the
//! world conformance suite, and the same episode driven by the built-in
//! planner executor gives bit-identical robot states and the same judgement
//! through every path (the physics is deterministic).
#![allow(clippy::unwrap_used)]

#[path = "../../../../crates/executors/tests/support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use pvla_executors::conformance::{self, Case, ConformanceOptions, PluginKind};
use pvla_executors::remote::{BlockingTransport, RemoteWorld, TransportConfig, serve_world};
use pvla_executors::{DriveReport, ExecutorError, PluginWorld, World};
use pvla_interface::{CollisionSource, EpisodeSpec};
use pvla_motion_planner::{MotionPlanner, PlannerConfig};
use pvla_transport::{Backend, ZenohConfig};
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
        conformance::exported_kinds(&plugin).unwrap(),
        [PluginKind::World]
    );
    let options = ConformanceOptions {
        plugin,
        sha256: None,
        config: config(),
        world_config: None,
        failure_config: None,
        episode: episode(),
    };
    let report = conformance::run_suite(&options, |case| conformance::run_case(case, &options));
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::of(PluginKind::World).len());
}

/// One oracle episode through `world` with the ground-truth targets of a
/// reference built-in world, so every path gets the same ones.
fn oracle_episode(world: &mut dyn World) -> DriveReport {
    let targets = oracle::projected_targets(&mut builtin(), &episode())
        .unwrap()
        .unwrap();
    let mut planner = MotionPlanner::new(PlannerConfig::default()).unwrap();
    oracle::run_with_targets(
        world,
        &mut planner,
        &episode(),
        &targets,
        CollisionSource::Depth,
    )
    .unwrap()
    .report
    .expect("the episode reaches the drive loop")
}

/// What must agree between two paths: everything but wall-clock timings.
fn assert_same(a: &DriveReport, b: &DriveReport, what: &str) {
    assert_eq!(
        a.robot_states, b.robot_states,
        "{what}: robot states differ"
    );
    assert_eq!(a.evaluation, b.evaluation, "{what}: evaluations differ");
    assert_eq!(a.outcome.success, b.outcome.success, "{what}");
    assert_eq!(a.outcome.failure, b.outcome.failure, "{what}");
    assert_eq!(
        (a.executor_calls, a.commands),
        (b.executor_calls, b.commands),
        "{what}"
    );
}

#[test]
fn the_sim_plugin_runs_the_same_episode_as_the_builtin() {
    let plugin = support::build_rust_plugin("pvla-widowx-sim");
    let mut loaded = PluginWorld::open(&plugin, None, &config()).unwrap();
    let mut inside = builtin();
    assert_eq!(loaded.describe(), inside.describe());
    let direct = oracle_episode(&mut inside);
    assert!(direct.outcome.success, "{:?}", direct.outcome);
    assert!(direct.commands >= 8, "{} commands", direct.commands);
    assert_same(&direct, &oracle_episode(&mut loaded), "plugin");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn zenoh(listen: Vec<String>, connect: Vec<String>) -> TransportConfig {
    TransportConfig {
        kind: Backend::Zenoh,
        zenoh: ZenohConfig {
            listen,
            connect,
            ..ZenohConfig::default()
        },
        ..TransportConfig::default()
    }
}

#[test]
fn the_sim_over_zenoh_runs_the_same_episode_as_in_process() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let server = BlockingTransport::open(&zenoh(vec![endpoint.clone()], vec![])).unwrap();
    let _served = serve_world(Box::new(builtin()), &server, "pvla/world/sim").unwrap();
    let client = zenoh(vec![], vec![endpoint]);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut remote = loop {
        match RemoteWorld::connect("pvla/world/sim", &client, Duration::from_secs(30)) {
            Ok(w) => break w,
            Err(e @ ExecutorError::Unreachable { .. }) if Instant::now() < deadline => {
                eprintln!("not yet: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("never connected: {e}"),
        }
    };
    let direct = oracle_episode(&mut builtin());
    assert!(direct.outcome.success, "{:?}", direct.outcome);
    assert_same(&direct, &oracle_episode(&mut remote), "zenoh");
}
