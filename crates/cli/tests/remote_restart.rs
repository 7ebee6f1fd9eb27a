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

use served::{
    Served, assert_each_episode_once, assert_unreachable_row, failure_reason, finish,
    free_endpoint, pipeline_extending, recorded, spawn_run, wait_for_failure, wait_for_records,
};

#[test]
fn killed_and_restarted_servers_cost_episodes_not_the_run() {
    let (w, e) = (free_endpoint(), free_endpoint());
    let world = Served::widowx_world("pvla/world/sim", &w);
    let executor = Served::executor("motion-planner", "pvla/executor/planner", &e);

    let dir = tempfile::tempdir().unwrap();
    let episodes = 18;
    let (pipeline, out) = pipeline_extending(
        dir.path(),
        "served",
        "examples/bridge_widowx.toml",
        &format!(
            "[world]\nremote = \"pvla/world/sim\"\ntimeout_ms = 3000\n[executor]\nremote = \"pvla/executor/planner\"\ntimeout_ms = 3000\ncollision = \"depth\"\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"{w}\", \"{e}\"]\n"
        ),
        episodes,
    );
    let log = out.join("episodes.jsonl");
    let mut run = spawn_run(&pipeline);

    wait_for_records(&log, 2, &mut run);
    world.kill();
    wait_for_failure(&log, 2, "unreachable", &mut run);
    let world = Served::widowx_world("pvla/world/sim", &w);
    let restarted = recorded(&log).len();
    wait_for_records(&log, restarted + 2, &mut run);
    let before_executor = recorded(&log).len();
    executor.kill();
    wait_for_failure(&log, before_executor, "unreachable", &mut run);
    let _executor = Served::executor("motion-planner", "pvla/executor/planner", &e);

    let stdout = finish(&pipeline, run);
    drop(world);
    let records = recorded(&log);
    assert_each_episode_once(&records, episodes as u64);
    let unreachable: Vec<usize> = (0..records.len())
        .filter(|&i| failure_reason(&records[i]).contains("unreachable"))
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
        records.iter().map(failure_reason).collect::<Vec<_>>()
    );
    assert_unreachable_row(&stdout, unreachable.len());
}
