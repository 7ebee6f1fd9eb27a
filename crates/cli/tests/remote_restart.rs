//! Remote faults never stop a run: with the world and the executor each
//! served by `pvla serve-*` in its own process, the world's server is killed
//! and restarted while `pvla run` is in its episodes, then the executor's.
//! Every planned episode is recorded exactly once, in plan order; the
//! episodes that met a dead server are failures that say "unreachable"; the
//! run reconnects and later episodes succeed again; the table counts the
//! unreachable episodes.
#![allow(clippy::unwrap_used)]

mod served;
use pvla_test_support as support;

use std::process::Stdio;

use served::{Served, free_endpoint, pvla, recorded, wait_for_failure, wait_for_records};

#[test]
fn killed_and_restarted_servers_cost_episodes_not_the_run() {
    let (w, e) = (free_endpoint(), free_endpoint());
    let world_args = [
        "serve-world",
        "--world",
        "widowx-sim",
        "--key",
        "pvla/world/sim",
        "--listen",
        &w,
    ];
    let executor_args = [
        "serve-executor",
        "--executor",
        "motion-planner",
        "--key",
        "pvla/executor/planner",
        "--listen",
        &e,
    ];
    let world = Served::start(&world_args);
    let executor = Served::start(&executor_args);

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let log = out.join("episodes.jsonl");
    let example = support::workspace_root().join("examples/bridge_widowx.toml");
    let pipeline = dir.path().join("served.toml");
    let episodes = 18;
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n[world]\nremote = \"pvla/world/sim\"\ntimeout_ms = 3000\n[executor]\nremote = \"pvla/executor/planner\"\ntimeout_ms = 3000\ncollision = \"depth\"\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"{w}\", \"{e}\"]\n[run]\ntasks = [\"carrot_on_plate\"]\nepisodes = {episodes}\noutput = {:?}\n",
            example.to_str().unwrap(),
            out.to_str().unwrap()
        ),
    )
    .unwrap();
    let mut run = pvla()
        .args(["run", pipeline.to_str().unwrap(), "--no-overlays"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    wait_for_records(&log, 2, &mut run);
    world.kill();
    wait_for_failure(&log, 2, "unreachable", &mut run);
    let world = Served::start(&world_args);
    let restarted = recorded(&log).len();
    wait_for_records(&log, restarted + 2, &mut run);
    let before_executor = recorded(&log).len();
    executor.kill();
    wait_for_failure(&log, before_executor, "unreachable", &mut run);
    let _executor = Served::start(&executor_args);

    let output = run.wait_with_output().unwrap();
    drop(world);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let records = recorded(&log);
    let indices: Vec<u64> = records
        .iter()
        .map(|r| r["episode"].as_u64().unwrap())
        .collect();
    assert_eq!(
        indices,
        (0..episodes).collect::<Vec<u64>>(),
        "lost or duplicated"
    );
    let reason = |r: &serde_json::Value| r["failure"]["reason"].as_str().unwrap_or("").to_string();
    let unreachable: Vec<usize> = (0..records.len())
        .filter(|&i| reason(&records[i]).contains("unreachable"))
        .collect();
    assert!(
        !unreachable.is_empty(),
        "no episode met a dead server: {records:#?}"
    );
    let last_unreachable = *unreachable.last().unwrap();
    assert!(
        records[last_unreachable + 1..]
            .iter()
            .any(|r| r["success"] == true),
        "no success after the last restart: {:#?}",
        records.iter().map(reason).collect::<Vec<_>>()
    );
    let row = stdout
        .lines()
        .find(|l| l.starts_with("  of which unreachable"))
        .unwrap_or_else(|| panic!("no unreachable row in\n{stdout}"));
    assert!(
        row.trim_end().ends_with(&unreachable.len().to_string()),
        "{row} vs {}",
        unreachable.len()
    );
}
