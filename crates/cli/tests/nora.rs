//! `pvla run` of `examples/nora15_widowx.toml` with the NORA sidecar
//! (`plugins/executors/nora/sidecar.py`, its **stub** model: no NORA-1.5 here)
//! killed and restarted mid-run: every planned episode is recorded once, in
//! order; those that met no sidecar are failures saying "unreachable"; the
//! episodes before and after are ordinary stub episodes (12 policy calls of
//! 5 rows, unnormalized here with the statistics fixture of
//! `plugins/executors/nora/tests/fixtures`). Needs python3 with eclipse-zenoh,
//! msgpack, numpy: SKIPPED loudly without, mandatory under CI=true.
#![allow(clippy::unwrap_used)]

mod served;
use pvla_test_support as support;

use std::process::Command;

use pvla_test_support::Announced;

use served::{
    assert_each_episode_once, assert_unreachable_row, failure_reason, finish, free_endpoint,
    pipeline_extending, recorded, spawn_run, wait_for_records,
};

fn python_ready() -> bool {
    support::require(
        "python3 with zenoh, msgpack, numpy for the NORA sidecar (python3 -m pip install \
         eclipse-zenoh==1.10.2 msgpack==1.2.4 numpy, as .ci/run does)",
        support::python_has("zenoh, msgpack, numpy"),
    )
}

fn sidecar(endpoint: &str) -> Announced {
    let mut command = Command::new("python3");
    command
        .arg(support::workspace_root().join("plugins/executors/nora/sidecar.py"))
        .args(["--stub", "--listen", endpoint]);
    Announced::start(command, "ready ")
}

#[test]
fn a_killed_and_restarted_nora_sidecar_costs_episodes_not_the_run() {
    if !python_ready() {
        return;
    }
    let endpoint = free_endpoint();
    let first = sidecar(&endpoint);
    let dir = tempfile::tempdir().unwrap();
    let stats =
        support::workspace_root().join("plugins/executors/nora/tests/fixtures/norm_stats.json");
    let episodes = 10;
    let (pipeline, out) = pipeline_extending(
        dir.path(),
        "nora",
        "examples/nora15_widowx.toml",
        &format!(
            "[executor.config]\nconnect = [\"{endpoint}\"]\ntimeout_ms = 3000\nstatistics = {:?}\n",
            stats.to_str().unwrap()
        ),
        episodes,
    );
    let log = out.join("episodes.jsonl");
    let mut run = spawn_run(&pipeline);
    wait_for_records(&log, 2, &mut run);
    first.kill();
    let killed_at = recorded(&log).len();
    wait_for_records(&log, killed_at + 2, &mut run);
    let second = sidecar(&endpoint);
    let stdout = finish(&pipeline, run);
    second.kill();

    let records = recorded(&log);
    assert_each_episode_once(&records, episodes as u64);
    let ordinary = |r: &serde_json::Value| {
        r["executor_calls"] == 12 && !failure_reason(r).contains("unreachable")
    };
    assert!(records[..2].iter().all(ordinary), "{records:#?}");
    let unreachable: Vec<usize> = (0..records.len())
        .filter(|&i| failure_reason(&records[i]).contains("executor unreachable"))
        .collect();
    // At least the two episodes recorded while it was down.
    assert!(
        unreachable.len() >= 2,
        "{:#?}",
        records.iter().map(failure_reason).collect::<Vec<_>>()
    );
    let last = *unreachable.last().unwrap();
    assert!(
        last + 1 < records.len() && records[last + 1..].iter().all(ordinary),
        "no ordinary episode after the restart: {:#?}",
        records.iter().map(failure_reason).collect::<Vec<_>>()
    );
    assert_unreachable_row(&stdout, unreachable.len());
}
