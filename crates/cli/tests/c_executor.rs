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

use served::{Served, free_endpoint, pipeline_extending, recorded, run_quietly};

/// Runs `sections` over the main example (two episodes) and returns the
/// records without their timings.
fn run(dir: &Path, name: &str, sections: &str) -> Vec<serde_json::Value> {
    let (pipeline, out) = pipeline_extending(dir, name, "examples/bridge_widowx.toml", sections, 2);
    let stdout = run_quietly(&pipeline);
    assert!(
        stdout.contains("executor cartesian-pick-place-c, grasps from perception"),
        "{stdout}"
    );
    recorded(&out.join("episodes.jsonl"))
        .into_iter()
        .map(|mut r| {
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
    let _world = Served::widowx_world("pvla/world/sim", &w);
    let _executor = Served::executor(executor.to_str().unwrap(), "pvla/executor/cartesian", &e);
    let served = run(
        dir.path(),
        "served",
        &format!(
            "[world]\nremote = \"pvla/world/sim\"\n[executor]\nremote = \"pvla/executor/cartesian\"\ncollision = \"none\"\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"{w}\", \"{e}\"]\n"
        ),
    );
    assert_eq!(served, builtin);
}
