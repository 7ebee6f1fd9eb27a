//! World plugins and the closed loop: the point-mass world of the Rust
//! example through `PluginWorld`, the C Cartesian pick-and-place executor
//! (conformance, and driving the point-mass world to the end of an
//! episode), and a description with the wrong schema version.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use std::path::{Path, PathBuf};

use pvla_conformance::{Case, ConformanceOptions};
use pvla_execution::{ExecutionError, Executor, World};
use pvla_interface::{
    Command, CommandKind, EndEffectorDeltas, EpisodeSpec, GripperAction, JointTrajectory,
};
use pvla_plugin_host::{PluginExecutor, PluginWorld};
use serde_json::json;

fn point_mass() -> PathBuf {
    support::build_rust_plugin("pvla-example-reachability")
}

fn cartesian() -> PathBuf {
    support::compile_c_plugin("examples/c-plugin/cartesian_pick_place.c")
}

fn episode() -> EpisodeSpec {
    EpisodeSpec {
        task: "reach_goal".into(),
        episode: 0,
        seed: Some(u64::MAX),
    }
}

fn options(plugin: &Path, config: serde_json::Value) -> ConformanceOptions {
    ConformanceOptions {
        episode: episode(),
        ..ConformanceOptions::new(plugin, config)
    }
}

#[test]
fn point_mass_world_through_the_abi() {
    let mut world = PluginWorld::open(&point_mass(), None, &json!({})).unwrap();
    let d = world.describe();
    assert_eq!(d.name, "point-mass");
    assert_eq!(
        d.commands,
        [CommandKind::EndEffectorDeltas, CommandKind::Gripper]
    );
    let first = world.reset(&episode()).unwrap();
    assert_eq!((first.rgb.width, first.rgb.height), (8, 6));
    assert_eq!(first.depth.as_ref().unwrap().data.len(), 48);
    let start = first.robot.end_effector.unwrap().position;
    // Goal (0.30, 0.10, 0.05) from the start (0.25, 0.0, 0.25).
    let report = world
        .apply(&Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[0.05, 0.10, -0.20, 0.0, 0.0, 0.0, 1.0]],
        }))
        .unwrap();
    let moved = report.robot.end_effector.unwrap().position;
    assert!((moved[2] - (start[2] - 0.20)).abs() < 1e-12, "{moved:?}");
    assert!((report.time_s - 0.2).abs() < 1e-12);
    let evaluation = world.evaluate().unwrap();
    assert!(evaluation.success, "{evaluation:?}");
    assert!(world.observe().unwrap().robot.end_effector.is_some());

    // Refused by the host: a kind the world does not accept, a NaN.
    let err = world
        .apply(&Command::JointTrajectory(JointTrajectory {
            joint_names: vec!["x".into()],
            dt: 0.1,
            positions: vec![vec![0.0]],
        }))
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("does not accept `joint_trajectory`"),
        "{err}"
    );
    let err = world
        .apply(&Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]],
        }))
        .unwrap_err();
    assert!(matches!(err, ExecutionError::InvalidRequest(_)), "{err}");

    // The aids: grasp_hint offered, collision_boxes not.
    let grasp = world.grasp_hint([0.3, 0.0, 0.02]).unwrap();
    assert_eq!(grasp.position, [0.3, 0.0, 0.02]);
    let err = world.collision_boxes().unwrap_err();
    assert!(
        matches!(
            err,
            ExecutionError::NotOffered {
                what: "collision_boxes",
                ..
            }
        ),
        "{err}"
    );
    let err = world
        .reset(&EpisodeSpec {
            task: "nope".into(),
            episode: 0,
            seed: None,
        })
        .unwrap_err();
    assert!(err.to_string().contains("unknown task `nope`"), "{err}");
}

#[test]
fn point_mass_world_passes_world_conformance_alone() {
    let plugin = point_mass();
    let mut opts = options(&plugin, json!({"center": [0.3, 0.0, 0.1], "radius": 0.5}));
    opts.world_config = Some(json!({}));
    let report = opts.run();
    assert!(report.passed(), "\n{}", report.table());
    for case in Case::WORLD {
        assert!(
            report.results.iter().any(|r| r.case == case),
            "{} missing\n{}",
            case.name(),
            report.table()
        );
    }
}

#[test]
fn cartesian_pick_place_passes_conformance() {
    let plugin = cartesian();
    let opts = options(&plugin, json!({}));
    let report = opts.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::EXECUTOR.len());
    let opts = options(
        &plugin,
        json!({"max_step_m": 0.03, "approach_height_m": 0.05}),
    );
    let report = opts.run();
    assert!(report.passed(), "\n{}", report.table());
}

#[test]
fn cartesian_pick_place_refuses_bad_configs() {
    let plugin = cartesian();
    for (config, expected) in [
        (json!({"speed": 1}), "unknown key `speed`"),
        (json!({"max_step_m": -0.1}), "max_step_m"),
        (json!({"max_step_m": "far"}), "expected a number"),
    ] {
        let err = PluginExecutor::open(&plugin, None, &config).err().unwrap();
        assert!(
            matches!(&err, ExecutionError::InvalidConfig(m) if m.contains(expected)),
            "{config}: {err}"
        );
    }
}

/// The C executor drives the point-mass world through a whole pick and place.
#[test]
fn cartesian_pick_place_closes_the_loop_on_the_point_mass_world() {
    let mut executor = PluginExecutor::open(&cartesian(), None, &json!({})).unwrap();
    let mut world = PluginWorld::open(&point_mass(), None, &json!({})).unwrap();
    executor.reset(&episode()).unwrap();
    let observation = world.reset(&episode()).unwrap();
    let mut request = pvla_conformance::valid_request(&executor.describe().slots).unwrap();
    let grasp = request.targets[0].grasp.clone().unwrap();
    let place = request.targets[1].position;
    request.robot = observation.robot.clone();
    request.observation = Some(observation);
    let mut gripper = Vec::new();
    let mut done = false;
    for step in 0..400 {
        request.step = step;
        if step > 0 {
            request.observation = None;
        }
        let answer = executor.execute(&request).unwrap();
        for command in &answer.commands {
            if let Command::Gripper(g) = command {
                gripper.push(g.action);
            }
            if let Command::EndEffectorDeltas(d) = command {
                let t = d.actions[0];
                let norm = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
                assert!(norm <= 0.02 + 1e-9, "step {step}: {norm} m");
            }
            request.robot = world.apply(command).unwrap().robot;
        }
        if answer.done {
            assert!(answer.failure.is_none(), "{answer:?}");
            done = true;
            break;
        }
    }
    assert!(done, "not done after 400 steps");
    assert_eq!(gripper, [GripperAction::Close, GripperAction::Open]);
    let end = request.robot.end_effector.unwrap().position;
    let release = place[2] + (grasp.position[2] - grasp.support_z) + 0.01;
    assert!((end[0] - place[0]).abs() < 0.005, "{end:?}");
    assert!((end[1] - place[1]).abs() < 0.005, "{end:?}");
    assert!((end[2] - (release + 0.08)).abs() < 0.005, "{end:?}");
}

#[test]
fn another_schema_version_is_refused_naming_both() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/wrong_schema.c");
    let err = PluginExecutor::open(&plugin, None, &json!({}))
        .err()
        .unwrap();
    let message = err.to_string();
    assert!(
        matches!(&err, ExecutionError::SchemaMismatch { plugin, host: 2, .. } if plugin == "1"),
        "{message}"
    );
    assert!(
        message.contains("version 1") && message.contains("version 2"),
        "{message}"
    );
}
