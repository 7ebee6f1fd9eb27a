//! A pure executor plugin in C (`examples/c-plugin/cartesian_pick_place.c`:
//! no observation of its own, a closed-loop Cartesian controller written
//! against `pvla_executor.h` alone) runs `pvla run` episodes against the
//! widowx-sim world three ways: the world built in, the world as its C ABI
//! plugin, and world and executor each served by `pvla serve-*` in its own
//! process over Zenoh. The records agree episode for episode.
#![allow(clippy::unwrap_used)]

mod served;
use pvla_test_support as support;

use std::path::Path;

use served::{Served, free_endpoint, pvla};

/// Run `pipeline` (a TOML text extending the main example) and return the
/// records without their timings.
fn run(dir: &Path, name: &str, sections: &str) -> Vec<serde_json::Value> {
    let example = support::workspace_root().join("examples/bridge_widowx.toml");
    let out = dir.join(name);
    let pipeline = dir.join(format!("{name}.toml"));
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n{sections}\n[run]\ntasks = [\"carrot_on_plate\"]\nepisodes = 2\noutput = {:?}\n",
            example.to_str().unwrap(),
            out.to_str().unwrap()
        ),
    )
    .unwrap();
    let output = pvla()
        .args([
            "run",
            pipeline.to_str().unwrap(),
            "--quiet",
            "--no-overlays",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{name}: {stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains("executor cartesian-pick-place-c, grasps from perception"),
        "{stdout}"
    );
    std::fs::read_to_string(out.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut r: serde_json::Value = serde_json::from_str(l).unwrap();
            let r = r.as_object_mut().unwrap();
            for timing in ["readout_s", "planning_s", "execution_s", "controller_s"] {
                r.remove(timing);
            }
            for slot in r["slots"].as_array_mut().unwrap() {
                slot.as_object_mut().unwrap().remove("readout_s");
            }
            serde_json::Value::Object(r.clone())
        })
        .collect()
}

#[test]
fn a_pure_c_executor_runs_against_the_world_in_process_as_a_plugin_and_served() {
    let executor = support::compile_c_plugin("examples/c-plugin/cartesian_pick_place.c");
    let world = support::build_rust_plugin("pvla-widowx-sim");
    let dir = tempfile::tempdir().unwrap();
    let executor_section = format!(
        "[executor]\nplugin = {:?}\ncollision = \"none\"\n",
        executor.to_str().unwrap()
    );
    let builtin = run(dir.path(), "builtin", &executor_section);
    assert_eq!(builtin.len(), 2);
    assert!(builtin.iter().all(|r| r["success"] == true), "{builtin:#?}");
    let plugin = run(
        dir.path(),
        "plugin",
        &format!(
            "{executor_section}[world]\nplugin = {:?}\n",
            world.to_str().unwrap()
        ),
    );
    assert_eq!(plugin, builtin);

    let (w, e) = (free_endpoint(), free_endpoint());
    let _world = Served::start(&[
        "serve-world",
        "--world",
        "widowx-sim",
        "--key",
        "pvla/world/sim",
        "--listen",
        &w,
    ]);
    let _executor = Served::start(&[
        "serve-executor",
        "--executor",
        executor.to_str().unwrap(),
        "--key",
        "pvla/executor/cartesian",
        "--listen",
        &e,
    ]);
    let served = run(
        dir.path(),
        "served",
        &format!(
            "[world]\nremote = \"pvla/world/sim\"\n[executor]\nremote = \"pvla/executor/cartesian\"\ncollision = \"none\"\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"{w}\", \"{e}\"]\n"
        ),
    );
    assert_eq!(served, builtin);
}
