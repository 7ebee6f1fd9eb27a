//! `pvla run` of `examples/pi05_widowx.toml` end to end: the shipped model
//! reads PICK and PLACE, the built-in `openpi` executor drives the WidowX
//! world through the real openpi protocol, against a **scripted test
//! policy** served on loopback by this test (a stand-in for pi0.5, which
//! this machine cannot run: `plugins/executors/openpi/tests/support/scripted.rs`).
//! With each guidance mode; a server error on the first call is the first
//! episode's recorded failure and the next episode runs; the records and
//! the table carry the controller accounting. `handoff` runs against the
//! scripted contact stand-in (same file), the planner's segments around it.
#![allow(clippy::unwrap_used)]

// Shared with pvla-openpi's own tests, which use every scripted failure.
#[allow(dead_code)]
#[path = "../../../plugins/executors/openpi/tests/support/scripted.rs"]
mod scripted;
mod served;
use pvla_test_support as support;

use std::collections::BTreeMap;
use std::path::Path;

use pvla_execution::World;
use pvla_interface::EpisodeSpec;
use pvla_openpi::server::PolicyServer;
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};

/// Two episodes of `examples/pi05_widowx.toml` against the policy at `uri`:
/// the run's stdout and its records.
fn run(
    dir: &Path,
    name: &str,
    uri: &str,
    guidance: &str,
    extra: &str,
) -> (String, Vec<serde_json::Value>) {
    let (pipeline, out) = served::pipeline_extending(
        dir,
        name,
        "examples/pi05_widowx.toml",
        &format!(
            "[executor.config]\nuri = {uri:?}\nguidance = {guidance:?}\ntimeout_ms = 5000\n{extra}"
        ),
        2,
    );
    let stdout = served::run_quietly(&pipeline);
    (stdout, served::recorded(&out.join("episodes.jsonl")))
}

#[test]
fn pvla_run_drives_the_widowx_world_through_the_openpi_protocol() {
    let mut world = WidowXWorld::new(SimConfig::default()).unwrap();
    let start = world
        .reset(&EpisodeSpec {
            task: "carrot_on_plate".into(),
            episode: 0,
            seed: None,
        })
        .unwrap()
        .robot
        .end_effector
        .unwrap()
        .position;
    let goal = [start[0], start[1], start[2] + 0.05];
    let dir = tempfile::tempdir().unwrap();
    for guidance in ["none", "overlay"] {
        let script = BTreeMap::from([(0, scripted::Scripted::Fail)]);
        let (make, calls) = scripted::factory(goal, script, None);
        let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
        let (table, records) = run(dir.path(), guidance, &server.uri(), guidance, "");
        assert!(table.contains("executor openpi"), "{table}");
        assert!(table.contains("controller (mean)"), "{table}");
        assert!(table.contains("executor calls (mean)"), "{table}");
        assert_eq!(records.len(), 2);
        let failed = &records[0];
        assert_eq!(failed["success"], false);
        let reason = failed["failure"]["reason"].as_str().unwrap();
        assert!(
            reason.contains("RuntimeError: scripted failure on call 0") && reason.contains("1011"),
            "{guidance}: {reason}"
        );
        // The next episode ran whole: 60 steps of 5 Hz, 4 actions a call,
        // after the world's 0.2 s settle.
        let next = &records[1];
        assert_eq!(next["executor_calls"], 15, "{guidance}: {next}");
        let world_s = next["controller_world_s"].as_f64().unwrap();
        assert!((world_s - 12.2).abs() < 0.05, "{guidance}: {world_s}");
        assert!(next["controller_s"].as_f64().unwrap() > 0.0);
        assert_eq!(calls.load(std::sync::atomic::Ordering::SeqCst), 16);
        // The contract's targets were read for both slots.
        assert_eq!(next["slots"].as_array().unwrap().len(), 2);
    }
}

#[test]
fn pvla_run_hands_the_contact_to_the_policy_between_planned_segments() {
    let approach = 0.08;
    let (make, prompts) = scripted::contact_factory(approach);
    let server = PolicyServer::serve("127.0.0.1:0", make).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (table, records) = run(
        dir.path(),
        "handoff",
        &server.uri(),
        "handoff",
        &format!(
            "handoff = {{ approach_height_m = {approach} }}\n[executor]\ncollision = \"depth\""
        ),
    );
    assert!(table.contains("executor openpi"), "{table}");
    assert!(table.contains("collision world from depth"), "{table}");
    assert_eq!(records.len(), 2);
    let prompts = prompts.lock().unwrap().clone();
    // Every policy call was a contact segment's, with the contract's PICK
    // or PLACE prompt; the planner had the approach, transfer and retreat.
    let policy_calls = prompts.len() as u64;
    let calls: u64 = records
        .iter()
        .map(|r| r["executor_calls"].as_u64().unwrap())
        .sum();
    assert_eq!(calls, policy_calls + 2 * 3, "{prompts:?}");
    for (i, r) in records.iter().enumerate() {
        // The grasp cue is the runner's grasp from perception.
        assert_eq!(r["slots"][0]["grasp"]["source"], "perception", "{r}");
        assert_eq!(r["success"], true, "episode {i}: {r}");
    }
    let kinds: Vec<&str> = prompts
        .iter()
        .map(|p| match p.as_str() {
            "put carrot on plate. Pick up the carrot." => "pick",
            "put carrot on plate. Place it on the plate." => "place",
            other => panic!("prompt {other:?}"),
        })
        .collect();
    // pick..., place..., pick..., place...: two episodes of two segments.
    let mut runs = kinds.clone();
    runs.dedup();
    assert_eq!(runs, ["pick", "place", "pick", "place"], "{kinds:?}");
}
