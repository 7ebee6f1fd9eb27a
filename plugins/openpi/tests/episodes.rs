//! The `openpi` executor driving the WidowX world through whole episodes
//! (`pvla_executors::drive`, as `pvla run` does), with a scripted test
//! policy served over the real protocol on loopback (a stand-in for pi0.5:
//! see `support/scripted.rs`). Then the failures: a server error, a server
//! killed mid-episode, a server that never answers, a wrong action
//! dimension; after each, the next episode runs.

mod support;

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;

use pvla_executors::{DriveLimits, ExecutorError, FromConfig, World, drive};
use pvla_interface::{CollisionWorld, EpisodeSpec, Observation, SlotTarget};
use pvla_openpi::OpenpiExecutor;
use pvla_openpi::server::PolicyServer;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use serde_json::json;
use support::scripted::{self, Scripted};

fn spec(episode: u32) -> EpisodeSpec {
    EpisodeSpec {
        task: "carrot_on_plate".into(),
        episode,
        seed: None,
    }
}

fn ee(observation: &Observation) -> [f64; 3] {
    observation.robot.end_effector.unwrap().position
}

fn executor(uri: &str, extra: serde_json::Value) -> OpenpiExecutor {
    let mut config = json!({"preset": "widowx", "uri": uri, "timeout_ms": 3000});
    for (k, v) in extra.as_object().unwrap() {
        config[k] = v.clone();
    }
    OpenpiExecutor::from_config(&config).unwrap()
}

fn targets(observation: &Observation) -> Vec<SlotTarget> {
    ["pick", "place"]
        .iter()
        .map(|slot| SlotTarget {
            slot: (*slot).into(),
            head: (*slot).into(),
            kind: pvla_interface::GeometryKind::Point,
            position: ee(observation),
            orientation_xyzw: None,
            image_point: [0.5, 0.5],
            heatmap: None,
            trajectory: None,
            grasp: None,
        })
        .collect()
}

/// One episode; the world's observation at its start and the report.
fn episode(
    world: &mut WidowXWorld,
    executor: &mut OpenpiExecutor,
    n: u32,
) -> (
    Observation,
    Result<pvla_executors::DriveReport, ExecutorError>,
) {
    let first = world.reset(&spec(n)).unwrap();
    let report = drive(
        world,
        executor,
        &spec(n),
        targets(&first),
        &first,
        CollisionWorld::empty(),
        DriveLimits::default(),
    );
    (first, report)
}

fn start_ee() -> [f64; 3] {
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();
    ee(&world.reset(&spec(0)).unwrap())
}

#[test]
fn a_scripted_policy_moves_the_arm_through_whole_episodes() {
    let start = start_ee();
    let goal = [start[0], start[1], start[2] + 0.06];
    let (make, calls) = scripted::factory(goal, BTreeMap::new(), None);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();
    for guidance in ["none", "overlay"] {
        let mut executor = executor(&server.uri(), json!({"guidance": guidance}));
        let before = calls.load(Ordering::SeqCst);
        let (first, report) = episode(&mut world, &mut executor, 0);
        let report = report.unwrap();
        // 60 control steps of the task, 4 rows (open-loop horizon) a call,
        // although each reply holds 6.
        assert_eq!(report.executor_calls, 15, "{guidance}");
        assert_eq!(calls.load(Ordering::SeqCst) - before, 15);
        assert_eq!(report.commands, 15);
        assert!(!report.outcome.success);
        let end = ee(&world.observe().unwrap());
        let off: f64 = (0..3)
            .map(|i| (end[i] - goal[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            off < 0.015,
            "{guidance}: the tool ended {off} m from the scripted goal ({end:?} vs {goal:?}, from {:?})",
            ee(&first)
        );
        assert!(report.call_seconds.iter().all(|s| *s > 0.0));
    }
}

#[test]
fn failures_are_recorded_and_the_next_episode_runs() {
    let start = start_ee();
    let goal = [start[0], start[1], start[2] + 0.03];
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();

    // Server error on the 3rd call: a traceback, close 1011.
    let script = BTreeMap::from([(2, Scripted::Fail)]);
    let (make, _) = scripted::factory(goal, script, None);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut ex = executor(&server.uri(), json!({}));
    let e = episode(&mut world, &mut ex, 0).1.unwrap_err().to_string();
    assert!(
        e.contains("RuntimeError: scripted failure on call 2") && e.contains("1011"),
        "{e}"
    );
    assert_eq!(
        episode(&mut world, &mut ex, 1).1.unwrap().executor_calls,
        15
    );
    drop(server);

    // A server that never answers: the per-call timeout.
    let script = BTreeMap::from([(1, Scripted::Hang)]);
    let (make, _) = scripted::factory(goal, script, None);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut ex = executor(&server.uri(), json!({"timeout_ms": 300}));
    let started = std::time::Instant::now();
    let e = episode(&mut world, &mut ex, 0).1.unwrap_err().to_string();
    assert!(e.contains("gave no reply within 300ms"), "{e}");
    // Not a timing claim: the timeout must end the episode, not hang it.
    assert!(started.elapsed().as_secs_f64() < 60.0);
    assert_eq!(
        episode(&mut world, &mut ex, 1).1.unwrap().executor_calls,
        15
    );
    drop(server);

    // A wrong action dimension: the episode's recorded failure.
    let script = BTreeMap::from([(0, Scripted::WrongDim)]);
    let (make, _) = scripted::factory(goal, script, None);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut ex = executor(&server.uri(), json!({}));
    let report = episode(&mut world, &mut ex, 0).1.unwrap();
    let failure = report.outcome.failure.unwrap();
    assert!(
        failure.reason.contains("shape [6, 5]") && failure.reason.contains("(H, 7)"),
        "{failure:?}"
    );
    assert_eq!(report.executor_calls, 1);
    assert_eq!(
        episode(&mut world, &mut ex, 1).1.unwrap().executor_calls,
        15
    );
    drop(server);

    // Killed mid-episode (while the client waits on call 4), then back on
    // the same port for the next episode.
    let (tx, rx) = std::sync::mpsc::channel();
    let script = BTreeMap::from([(3, Scripted::Signal)]);
    let (make, _) = scripted::factory(goal, script, Some(tx));
    let mut server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let addr = server.local_addr().to_string();
    let mut ex = executor(&server.uri(), json!({}));
    let killer = std::thread::spawn(move || {
        rx.recv().unwrap();
        server.kill();
    });
    let e = episode(&mut world, &mut ex, 0).1.unwrap_err().to_string();
    killer.join().unwrap();
    assert!(e.contains("policy unreachable at ws://127.0.0.1:"), "{e}");
    // Nobody there: refused.
    let e = episode(&mut world, &mut ex, 1).1.unwrap_err().to_string();
    assert!(
        e.contains("policy unreachable") && e.contains("cannot connect"),
        "{e}"
    );
    let (make, _) = scripted::factory(goal, BTreeMap::new(), None);
    let _back = PolicyServer::serve(&addr, make).unwrap();
    assert_eq!(
        episode(&mut world, &mut ex, 2).1.unwrap().executor_calls,
        15
    );
}
