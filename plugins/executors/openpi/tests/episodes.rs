//! The `openpi` executor driving the WidowX world through whole episodes
//! (`pvla_execution::drive`, as `pvla run` does), with a scripted test
//! policy served over the real protocol on loopback (a stand-in for pi0.5:
//! see `support/scripted.rs`). Then the failures: a server error, a server
//! killed mid-episode, a server that never answers, a wrong action
//! dimension; after each, the next episode runs.
#![allow(clippy::unwrap_used)]

mod support;

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;

use pvla_execution::{DriveLimits, ExecutionError, FromConfig, World, drive};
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
        .map(|slot| SlotTarget::point(slot, slot, ee(observation), [0.5, 0.5]))
        .collect()
}

/// One episode; the world's observation at its start and the report.
fn episode(
    world: &mut WidowXWorld,
    executor: &mut OpenpiExecutor,
    n: u32,
) -> (
    Observation,
    Result<pvla_execution::DriveReport, ExecutionError>,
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

/// `guidance = "handoff"` on the ground-truth targets (the oracle's PICK
/// and PLACE, the world's grasp hint, the simulator's boxes): the planner's
/// approach, the scripted contact policy's grasp, the planned transfer, its
/// place, the planned retreat; the carrot ends on the plate. Then a policy
/// that never closes: the grasp segment's recorded failure, and the next
/// episode runs.
#[test]
fn handoff_plans_around_the_policy_s_contact() {
    let config = SimConfig {
        grasp_hint: true,
        ..SimConfig::default()
    };
    let mut world = WidowXWorld::new(config).unwrap();
    let mut reference = WidowXWorld::new(config).unwrap();
    let approach = 0.08;
    let handoff_episode = |world: &mut WidowXWorld,
                           reference: &mut WidowXWorld,
                           executor: &mut OpenpiExecutor,
                           n: u32| {
        let truth = pvla_widowx_sim::oracle::projected_targets(reference, &spec(n))
            .unwrap()
            .unwrap();
        let first = world.reset(&spec(n)).unwrap();
        let grasp = world.grasp_hint(truth.targets.pick.to_array()).unwrap();
        let target = |slot: &str, p: glam::DVec3, image_point, grasp| SlotTarget {
            grasp,
            ..SlotTarget::point(slot, slot, p.to_array(), image_point)
        };
        let targets = vec![
            target("pick", truth.targets.pick, truth.pick_point, Some(grasp)),
            target("place", truth.targets.place, truth.place_point, None),
        ];
        let collision = CollisionWorld {
            source: pvla_interface::CollisionSource::Simulator,
            obstacles: world.collision_boxes().unwrap(),
        };
        drive(
            world,
            executor,
            &spec(n),
            targets,
            &first,
            collision,
            DriveLimits::default(),
        )
    };

    let (make, prompts) = scripted::contact_factory(approach);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut ex = executor(
        &server.uri(),
        json!({"guidance": "handoff", "handoff": {"approach_height_m": approach}}),
    );
    let d = pvla_execution::Executor::describe(&ex);
    assert!(d.slots[0].grasp && !d.slots[1].grasp, "{d:?}");
    let report = handoff_episode(&mut world, &mut reference, &mut ex, 0).unwrap();
    let prompts = std::mem::take(&mut *prompts.lock().unwrap());
    assert!(
        report.outcome.success,
        "{:?} after prompts {prompts:?}",
        report.outcome
    );
    let grasp_calls = prompts.iter().filter(|p| p.contains("Pick up")).count();
    let place_calls = prompts.iter().filter(|p| p.contains("Place it on")).count();
    assert_eq!(grasp_calls + place_calls, prompts.len(), "{prompts:?}");
    assert!(grasp_calls >= 2 && place_calls >= 1, "{prompts:?}");
    // The grasp prompts all came before the place prompts.
    assert!(prompts[..grasp_calls].iter().all(|p| p.contains("Pick up")));
    // approach, transfer, retreat planned: one call each, beside the policy's.
    assert_eq!(report.executor_calls as usize, prompts.len() + 3);
    drop(server);

    // The goal policy never closes the gripper: after `policy_calls` calls
    // the grasp segment gives up, recorded; the next episode runs.
    let start = start_ee();
    let (make, calls) = scripted::factory(start, BTreeMap::new(), None);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let mut ex = executor(
        &server.uri(),
        json!({"guidance": "handoff", "handoff": {"policy_calls": 3}}),
    );
    for n in 0..2 {
        let report = handoff_episode(&mut world, &mut reference, &mut ex, n).unwrap();
        let failure = report.outcome.failure.unwrap();
        assert_eq!(failure.stage, pvla_interface::FailureStage::Grasp);
        assert!(
            failure
                .reason
                .contains("did not close the gripper and lift 0.03 m within 3 calls"),
            "{failure:?}"
        );
        // The approach, 3 policy calls, the call that gives up.
        assert_eq!(report.executor_calls, 5);
    }
    assert_eq!(calls.load(Ordering::SeqCst), 6);
}
