//! The NORA sidecar (`sidecar.py`, run by python3 with PyPI eclipse-zenoh
//! 1.10.2, msgpack and numpy) with its **stub** model, behind the real
//! remote executor protocol on loopback Zenoh (multicast scouting off), and
//! the `nora` executor unnormalizing with the statistics fixture
//! `tests/fixtures/norm_stats.json`. Without those packages each test says
//! SKIPPED loudly; under CI=true it fails instead.
#![allow(clippy::unwrap_used)]

use pvla_test_support::{Announced, free_endpoint};
use std::path::{Path, PathBuf};
use std::process::Command;

use pvla_execution::{DriveLimits, ExecutionError, Executor, FromConfig, World, drive};
use pvla_interface::{CollisionWorld, EpisodeSpec, ExecuteRequest, SlotTarget};
use pvla_nora::NoraExecutor;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};
use serde_json::json;

const PIP_INSTALL: &str = "python3 -m pip install eclipse-zenoh==1.10.2 msgpack==1.2.4 numpy";

fn python(test: &str) -> bool {
    pvla_test_support::require(
        &format!("python3 with zenoh, msgpack, numpy for {test} ({PIP_INSTALL})"),
        pvla_test_support::python_has("zenoh, msgpack, numpy"),
    )
}

pub fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/norm_stats.json")
}

/// The sidecar, started with `args` listening on `endpoint`, once it says
/// `ready`; killed on drop.
fn start_sidecar(endpoint: &str, args: &[&str]) -> Announced {
    let mut command = Command::new("python3");
    command
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("sidecar.py"))
        .args(["--stub", "--listen", endpoint])
        .args(args);
    Announced::start(command, "ready pvla/executor/nora stub")
}

fn spec(episode: u32) -> EpisodeSpec {
    EpisodeSpec {
        task: "carrot_on_plate".into(),
        episode,
        seed: None,
    }
}

fn targets(position: [f64; 3]) -> Vec<SlotTarget> {
    ["pick", "place"]
        .iter()
        .map(|slot| SlotTarget::point(slot, slot, position, [0.5, 0.5]))
        .collect()
}

/// The first step's rows for a fresh episode.
fn first_rows(executor: &mut NoraExecutor, world: &mut WidowXWorld) -> Vec<[f64; 7]> {
    let observation = world.reset(&spec(0)).unwrap();
    executor.reset(&spec(0)).unwrap();
    let step = executor
        .execute(&ExecuteRequest {
            step: 0,
            targets: targets(observation.robot.end_effector.unwrap().position),
            robot: observation.robot.clone(),
            observation: Some(observation),
            collision: CollisionWorld::empty(),
        })
        .unwrap();
    assert!(!step.done);
    let [pvla_interface::Command::EndEffectorDeltas(d)] = step.commands.as_slice() else {
        panic!("{:?}", step.commands)
    };
    assert_eq!(d.rate_hz, 5.0);
    d.actions.clone()
}

/// The stub's rows 0 and 1 unnormalized with the fixture's `bridge_orig`
/// (q01 -0.02 -0.04 -0.03 -0.1 -0.2 -0.3, q99 0.02 0.04 0.05 0.1 0.2 0.5;
/// the gripper unmasked): by hand, row 0 is x = -1 + 2 j / 34.
const GOLDEN: [[f64; 7]; 2] = [
    [
        -0.02,
        -0.037_647_058_823_529_41,
        -0.025_294_117_647_058_82,
        -0.082_352_941_176_470_59,
        -0.152_941_176_470_588_25,
        -0.182_352_941_176_470_55,
        1.0,
    ],
    [
        -0.011_764_705_882_352_94,
        -0.021_176_470_588_235_29,
        -0.008_823_529_411_764_71,
        -0.041_176_470_588_235_29,
        -0.070_588_235_294_117_65,
        -0.017_647_058_823_529_35,
        0.0,
    ],
];

fn assert_golden(rows: &[[f64; 7]], what: &str) {
    assert_eq!(rows.len(), 5, "{what}: the sidecar's horizon");
    for (r, want) in rows.iter().zip(GOLDEN) {
        for i in 0..7 {
            assert!((r[i] - want[i]).abs() < 1e-12, "{what}: {r:?} vs {want:?}");
        }
    }
}

#[test]
fn the_stub_sidecar_speaks_the_protocol_and_either_side_unnormalizes() {
    if !python("the_stub_sidecar_speaks_the_protocol_and_either_side_unnormalizes") {
        return;
    }
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();
    let stats = fixture();
    let stats = stats.to_str().unwrap();

    // Normalized from the sidecar, unnormalized here.
    let endpoint = free_endpoint();
    let sidecar = start_sidecar(&endpoint, &[]);
    let config = json!({"connect": [endpoint], "timeout_ms": 5000, "statistics": stats});
    let mut ex = NoraExecutor::from_config(&config).unwrap();
    assert_golden(&first_rows(&mut ex, &mut world), "normalized sidecar");
    // A whole episode: 60 control steps of 5 rows per call.
    let first = world.reset(&spec(1)).unwrap();
    let report = drive(
        &mut world,
        &mut ex,
        &spec(1),
        targets([0.3, 0.0, 0.05]),
        &first,
        CollisionWorld::empty(),
        DriveLimits::default(),
    )
    .unwrap();
    assert_eq!(report.executor_calls, 12);
    assert_eq!(report.commands, 12);
    // Normalized actions and no statistics: refused, naming what is missing.
    let mut bare =
        NoraExecutor::from_config(&json!({"connect": [endpoint], "timeout_ms": 5000})).unwrap();
    let e = bare.reset(&spec(0)).unwrap_err().to_string();
    assert!(
        e.contains("sends normalized actions; give `statistics`"),
        "{e}"
    );
    drop(sidecar);

    // Unnormalized by the sidecar with the same fixture: the same rows, not
    // unnormalized twice (the executor has statistics, and must not use them).
    let endpoint = free_endpoint();
    let _sidecar = start_sidecar(&endpoint, &["--stats", stats]);
    let config = json!({"connect": [endpoint], "timeout_ms": 5000, "statistics": stats});
    let mut ex = NoraExecutor::from_config(&config).unwrap();
    assert_golden(&first_rows(&mut ex, &mut world), "unnormalized sidecar");
}

#[test]
fn no_sidecar_is_unreachable_and_a_late_one_is_used() {
    if !python("no_sidecar_is_unreachable_and_a_late_one_is_used") {
        return;
    }
    let endpoint = free_endpoint();
    let config = json!({"connect": [endpoint], "timeout_ms": 1500, "statistics": fixture().to_str().unwrap()});
    let mut ex = NoraExecutor::from_config(&config).unwrap();
    let e = ex.reset(&spec(0)).unwrap_err();
    assert!(matches!(e, ExecutionError::Unreachable { .. }), "{e}");
    assert!(
        pvla_remote::unreachable_failure(&e)
            .unwrap()
            .reason
            .starts_with("executor unreachable: `pvla/executor/nora/describe`"),
        "{e}"
    );
    let _sidecar = start_sidecar(&endpoint, &[]);
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();
    // Zenoh reconnects to the endpoint on its own schedule: allow it a while.
    let started = std::time::Instant::now();
    loop {
        match ex.reset(&spec(0)) {
            Ok(()) => break,
            Err(ExecutionError::Unreachable { .. }) if started.elapsed().as_secs() < 60 => {}
            Err(e) => panic!("{e}"),
        }
    }
    assert_golden(&first_rows(&mut ex, &mut world), "late sidecar");
}
