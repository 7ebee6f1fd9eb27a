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

use std::process::{Command, Stdio};

use pvla_test_support::Announced;

use served::{free_endpoint, pvla, recorded, wait_for_records};

fn python_ready() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import zenoh, msgpack, numpy"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        let why = "python3 cannot import zenoh, msgpack, numpy (python3 -m pip install eclipse-zenoh==1.10.2 msgpack==1.2.4 numpy, as .ci/run does)";
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("the NORA sidecar restart test is mandatory under CI=true: {why}");
        }
        eprintln!("\n!!!!!!!! SKIPPED the NORA sidecar restart test: {why} !!!!!!!!\n");
    }
    ok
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
    let out = dir.path().join("run");
    let log = out.join("episodes.jsonl");
    let example = support::workspace_root().join("examples/nora15_widowx.toml");
    let stats =
        support::workspace_root().join("plugins/executors/nora/tests/fixtures/norm_stats.json");
    let pipeline = dir.path().join("nora.toml");
    let episodes = 10;
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n[executor.config]\nconnect = [\"{endpoint}\"]\ntimeout_ms = 3000\nstatistics = {:?}\n[run]\ntasks = [\"carrot_on_plate\"]\nepisodes = {episodes}\noutput = {:?}\n",
            example.to_str().unwrap(),
            stats.to_str().unwrap(),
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
    first.kill();
    let killed_at = recorded(&log).len();
    wait_for_records(&log, killed_at + 2, &mut run);
    let second = sidecar(&endpoint);
    let output = run.wait_with_output().unwrap();
    second.kill();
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
    let ordinary =
        |r: &serde_json::Value| r["executor_calls"] == 12 && !reason(r).contains("unreachable");
    assert!(records[..2].iter().all(ordinary), "{records:#?}");
    let unreachable: Vec<usize> = (0..records.len())
        .filter(|&i| reason(&records[i]).contains("executor unreachable"))
        .collect();
    // At least the two episodes recorded while it was down.
    assert!(
        unreachable.len() >= 2,
        "{:#?}",
        records.iter().map(reason).collect::<Vec<_>>()
    );
    let last = *unreachable.last().unwrap();
    assert!(
        last + 1 < records.len() && records[last + 1..].iter().all(ordinary),
        "no ordinary episode after the restart: {:#?}",
        records.iter().map(reason).collect::<Vec<_>>()
    );
    let row = stdout
        .lines()
        .find(|l| l.starts_with("  of which unreachable"))
        .unwrap_or_else(|| panic!("no unreachable row in\n{stdout}"));
    assert!(
        row.trim_end().ends_with(&unreachable.len().to_string()),
        "{row}"
    );
}
