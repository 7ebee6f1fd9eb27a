//! `pvla sim oracle` is a targets file run by the runner, not an episode
//! loop of its own: its records are those of `pvla run --targets` with the
//! targets `pvla sim targets` writes for the same plan, `--seed` means what
//! it means for `pvla run`, and a pipeline whose world is not the WidowX
//! sim is refused at its `[world]`.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

use pvla_test_support::workspace_root;

fn pvla(args: &[&str]) -> Output {
    let output = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .current_dir(workspace_root())
        .args(args)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "pvla {args:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// Every record of a run, wall-clock timings left out (they are the only
/// fields two runs of the same episodes may differ in).
fn records(dir: &Path) -> Vec<serde_json::Value> {
    fn strip(value: &mut serde_json::Value) {
        match value {
            serde_json::Value::Object(map) => {
                for key in [
                    "readout_s",
                    "planning_s",
                    "execution_s",
                    "controller_s",
                    "solve_time_s",
                ] {
                    map.remove(key);
                }
                map.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    std::fs::read_to_string(dir.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|line| {
            let mut record = serde_json::from_str(line).unwrap();
            strip(&mut record);
            record
        })
        .collect()
}

const PLAN: [&str; 6] = [
    "--seed",
    "5",
    "--tasks",
    "carrot_on_plate,stack_cube",
    "--episodes",
    "2",
];

#[test]
fn the_oracle_gives_the_records_of_a_run_with_its_targets() {
    let dir = tempfile::tempdir().unwrap();
    let (oracle, run) = (dir.path().join("oracle"), dir.path().join("run"));
    let targets = dir.path().join("targets.jsonl");
    let path = |p: &Path| p.to_str().unwrap().to_string();
    let quiet = ["--no-overlays", "--quiet"];

    let mut args = vec!["sim", "oracle", "examples/bridge_widowx.toml"];
    let oracle_out = path(&oracle);
    args.extend(PLAN);
    args.extend(["--out", &oracle_out]);
    args.extend(quiet);
    let table = String::from_utf8(pvla(&args).stdout).unwrap();
    assert!(
        table.contains("Carrot") && table.contains("Stack"),
        "{table}"
    );

    let targets_out = path(&targets);
    let mut args = vec!["sim", "targets", "examples/bridge_widowx.toml"];
    args.extend(PLAN);
    args.extend(["--out", &targets_out]);
    pvla(&args);
    // The oracle ran exactly the targets `pvla sim targets` writes.
    assert_eq!(
        std::fs::read_to_string(oracle.join("oracle_targets.jsonl")).unwrap(),
        std::fs::read_to_string(&targets).unwrap()
    );

    let run_out = path(&run);
    let mut args = vec![
        "run",
        "examples/bridge_widowx.toml",
        "--targets",
        &targets_out,
    ];
    args.extend(PLAN);
    args.extend(["--out", &run_out]);
    args.extend(quiet);
    pvla(&args);

    let (a, b) = (records(&oracle), records(&run));
    assert_eq!(a.len(), 4);
    assert_eq!(a, b);
    // `--seed 5` draws the run's layout seeds: one per task and episode,
    // not 5, 6, ...
    let seeds: Vec<u64> = a.iter().map(|r| r["seed"].as_u64().unwrap()).collect();
    assert!(seeds.iter().all(|s| *s != 5 && *s != 6), "{seeds:?}");
    let mut unique = seeds.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), 4, "{seeds:?}");
}

#[test]
fn the_oracle_refuses_a_world_that_is_not_the_widowx_sim() {
    let output = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .current_dir(workspace_root())
        .args(["sim", "oracle", "examples/libero_object.toml", "--quiet"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("libero_object.toml") && stderr.contains("WidowX sim"),
        "{stderr}"
    );
}
