//! `pvla run --workers 2`, `--shard I/N` and `pvla merge`: two workers, and
//! three shards of a run merged, hold the serial run's records and summary; a shard killed mid-episode
//! and resumed loses and repeats nothing; `pvla merge` refuses a missing
//! shard, a shard given twice, an unfinished shard and a shard of another
//! pipeline, naming the directory; bad `--shard` values are refused.
#![allow(clippy::unwrap_used)]

mod served;
use pvla_test_support as support;

use std::path::Path;

use served::{pipeline_extending, pvla, recorded};

/// Five episodes of two tasks: shards of 3 get 4, 3 and 3 of the ten.
const SECTIONS: &str = "[run]\ntasks = [\"carrot_on_plate\", \"spoon_on_towel\"]\n";

/// The records without their timings, which differ run to run.
fn outcomes(dir: &Path) -> Vec<serde_json::Value> {
    recorded(&dir.join("episodes.jsonl"))
        .into_iter()
        .map(|mut r| {
            let r = r.as_object_mut().unwrap();
            for timing in [
                "readout_s",
                "planning_s",
                "execution_s",
                "controller_s",
                "overlay",
            ] {
                r.remove(timing);
            }
            for slot in r["slots"].as_array_mut().unwrap() {
                slot.as_object_mut().unwrap().remove("readout_s");
            }
            for plan in r["plans"].as_array_mut().into_iter().flatten() {
                plan.as_object_mut().unwrap().remove("solve_time_s");
            }
            serde_json::Value::Object(r.clone())
        })
        .collect()
}

/// The summary's counts: every task's successes, episodes and failures.
fn counts(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    let tasks: Vec<serde_json::Value> = summary["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| serde_json::json!([t["task"], t["successes"], t["episodes"], t["failures"]]))
        .collect();
    serde_json::json!({"tasks": tasks, "episodes": summary["episodes"], "setup": summary["setup"]})
}

/// `pvla run PIPELINE --quiet --no-overlays --episodes 5 ARGS...`.
fn pvla_run(pipeline: &Path, args: &[&str]) -> std::process::Output {
    pvla()
        .args([
            "run",
            pipeline.to_str().unwrap(),
            "--quiet",
            "--no-overlays",
        ])
        .args(["--episodes", "5"])
        .args(args)
        .output()
        .unwrap()
}

/// Shard `shard` into `out`, resuming it when `resume`.
fn run_shard(pipeline: &Path, shard: &str, out: &Path, resume: bool) -> std::process::Output {
    let out = out.to_str().unwrap();
    let mut args = vec!["--shard", shard, "--out", out];
    if resume {
        args.push("--resume");
    }
    pvla_run(pipeline, &args)
}

/// `output` failed and its stderr says `expected`.
fn assert_refused(output: &std::process::Output, expected: &str) {
    assert!(!output.status.success(), "not refused: {expected}");
    assert!(stderr(output).contains(expected), "{}", stderr(output));
}

fn merge(shards: &[&Path], out: &Path) -> std::process::Output {
    let mut command = pvla();
    command.arg("merge");
    for s in shards {
        command.arg(s);
    }
    command
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap()
}

fn stderr(output: &std::process::Output) -> String {
    String::from_utf8_lossy(&output.stderr).to_string()
}

#[test]
fn merged_shards_are_the_serial_run_and_merge_refuses_what_is_not_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (pipeline, _) = pipeline_extending(root, "main", "examples/bridge_widowx.toml", "", 5);
    std::fs::write(
        &pipeline,
        std::fs::read_to_string(&pipeline)
            .unwrap()
            .replace("[run]\ntasks = [\"carrot_on_plate\"]\n", SECTIONS),
    )
    .unwrap();
    let serial = root.join("serial");
    let output = pvla_run(&pipeline, &["--out", serial.to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert_eq!(outcomes(&serial).len(), 10);

    // Two workers: the same records, in the order they finished.
    let parallel = root.join("workers");
    let output = pvla_run(
        &pipeline,
        &["--workers", "2", "--out", parallel.to_str().unwrap()],
    );
    assert!(output.status.success(), "{}", stderr(&output));
    let in_plan_order = |dir: &Path| {
        let mut records = outcomes(dir);
        records.sort_by_key(|r| {
            (
                r["task"].as_str().unwrap().to_string(),
                r["episode"].as_u64(),
            )
        });
        records
    };
    assert_eq!(in_plan_order(&parallel), in_plan_order(&serial));
    assert_eq!(counts(&parallel), counts(&serial));
    // The workers' run killed mid-way (three records kept, a fragment of
    // the fourth) and resumed with two workers: nothing lost or repeated.
    let log = parallel.join("episodes.jsonl");
    let full = std::fs::read_to_string(&log).unwrap();
    let kept: String = full.lines().take(3).map(|l| format!("{l}\n")).collect();
    let fourth = full.lines().nth(3).unwrap();
    std::fs::write(&log, format!("{kept}{}", &fourth[..30])).unwrap();
    let output = pvla_run(
        &pipeline,
        &[
            "--workers",
            "2",
            "--resume",
            "--out",
            parallel.to_str().unwrap(),
        ],
    );
    assert!(output.status.success(), "resume: {}", stderr(&output));
    assert_eq!(in_plan_order(&parallel), in_plan_order(&serial));

    let shard_dirs: Vec<_> = (0..3).map(|i| root.join(format!("shard{i}"))).collect();
    for (i, d) in shard_dirs.iter().enumerate() {
        let output = run_shard(&pipeline, &format!("{i}/3"), d, false);
        assert!(output.status.success(), "shard {i}: {}", stderr(&output));
    }
    assert_eq!(
        shard_dirs
            .iter()
            .map(|d| outcomes(d).len())
            .collect::<Vec<_>>(),
        [4, 3, 3]
    );

    // Shard 1 killed mid-way: one record kept, a fragment of the next.
    let log = shard_dirs[1].join("episodes.jsonl");
    let full = std::fs::read_to_string(&log).unwrap();
    let first_line = full.lines().next().unwrap();
    std::fs::write(
        &log,
        format!("{first_line}\n{}", &full[first_line.len() + 1..][..40]),
    )
    .unwrap();
    let all: Vec<&Path> = shard_dirs.iter().map(|d| d.as_path()).collect();
    let refused = merge(&all, &root.join("early"));
    assert_refused(&refused, "partial record");
    assert_refused(&refused, "shard1");
    let output = run_shard(&pipeline, "1/3", &shard_dirs[1], true);
    assert!(output.status.success(), "resume: {}", stderr(&output));
    assert_eq!(outcomes(&shard_dirs[1]).len(), 3);

    let merged = root.join("merged");
    let output = merge(&[&shard_dirs[2], &shard_dirs[0], &shard_dirs[1]], &merged);
    assert!(output.status.success(), "{}", stderr(&output));
    let (merged_records, serial_records) = (outcomes(&merged), outcomes(&serial));
    assert_eq!(merged_records.len(), serial_records.len());
    for (m, s) in merged_records.iter().zip(&serial_records) {
        assert_eq!(m, s);
    }
    assert_eq!(counts(&merged), counts(&serial));
    let table = String::from_utf8_lossy(&output.stdout);
    assert!(table.contains("merged 3 shards"), "{table}");

    // A missing shard, a shard twice.
    let output = merge(&all[..2], &root.join("m1"));
    assert_refused(&output, "missing: 2/3");
    let output = merge(&[all[0], all[1], all[2], all[0]], &root.join("m2"));
    assert_refused(&output, "shard 0/3 is given twice");
    // An unfinished shard: the last record gone.
    let log = shard_dirs[2].join("episodes.jsonl");
    let kept: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .take(2)
        .map(|l| format!("{l}\n"))
        .collect();
    let saved = std::fs::read_to_string(&log).unwrap();
    std::fs::write(&log, kept.concat()).unwrap();
    let output = merge(&all, &root.join("m3"));
    assert_refused(&output, "recorded 2 of its 3 episodes");
    assert_refused(&output, "--resume");
    std::fs::write(&log, saved).unwrap();
    // A shard of another pipeline (another grasp option).
    let other = root.join("other.toml");
    std::fs::write(
        &other,
        format!(
            "extends = {:?}\n[grasp]\nopening_margin_m = 0.02\n",
            pipeline.to_str().unwrap()
        ),
    )
    .unwrap();
    let foreign = root.join("foreign");
    let output = run_shard(&other, "2/3", &foreign, false);
    assert!(output.status.success(), "{}", stderr(&output));
    let output = merge(&[all[0], all[1], &foreign], &root.join("m4"));
    assert_refused(&output, "a shard of another pipeline");
    assert_refused(&output, "foreign");
    // An output that already holds a run.
    assert_refused(&merge(&all, &merged), "already holds a run");
}

#[test]
fn bad_worker_counts_are_refused_before_anything_runs() {
    let main = Path::new("examples/bridge_widowx.toml");
    assert_refused(
        &pvla_run(main, &["--workers", "0"]),
        "--workers 0: a run needs at least one worker",
    );
    // A remote world serves one episode at a time: refused before any
    // connection is tried.
    let dir = tempfile::tempdir().unwrap();
    let (remote, _) = pipeline_extending(
        dir.path(),
        "remote",
        "examples/bridge_widowx.toml",
        "[world]\nremote = \"pvla/world/sim\"\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"tcp/127.0.0.1:9\"]\n",
        2,
    );
    assert_refused(
        &pvla_run(&remote, &["--workers", "2"]),
        "the world is remote (`pvla/world/sim`)",
    );
}

#[test]
fn bad_shard_values_are_refused_by_name() {
    for (shard, expected) in [
        ("3/3", "shards of 3 are 0/3 to 2/3"),
        ("0/0", "at least one shard"),
        ("a/2", "index `a` is not a whole number"),
        ("2", "expected I/N"),
    ] {
        let output = pvla_run(
            Path::new("examples/bridge_widowx.toml"),
            &["--shard", shard],
        );
        assert_refused(&output, &format!("--shard `{shard}`"));
        assert_refused(&output, expected);
    }
}
