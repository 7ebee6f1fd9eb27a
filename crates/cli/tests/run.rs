//! `pvla run` end to end on the embedded WidowX sim with the shipped model:
//! a run killed mid-way and resumed has every episode exactly once.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn pvla(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pvla"))
        .current_dir(workspace_root())
        .args(args)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The complete lines of `episodes.jsonl` (a line still being written while
/// the run is alive is not one yet).
fn records(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("episodes.jsonl"))
        .unwrap_or_default()
        .split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

const PIPELINE: &str = "examples/bridge_widowx.toml";

#[test]
fn a_killed_run_resumes_without_duplicates_or_gaps() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("run");
    let dir_s = dir.to_str().unwrap();
    let args = [
        "run",
        PIPELINE,
        "--out",
        dir_s,
        "--tasks",
        "stack_cube,carrot_on_plate",
        "--episodes",
        "2",
        "--quiet",
    ];
    let mut child = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .current_dir(workspace_root())
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Kill it as soon as the first episode is on disk.
    let started = Instant::now();
    while records(&dir).is_empty() {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
            panic!("pvla run ended before its first episode ({status}): {err}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "no episode recorded"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = records(&dir);
    assert!(!before.is_empty() && before.len() < 4, "{}", before.len());

    // Without --resume the recorded run is refused, not overwritten.
    let refused = pvla(&args);
    assert!(!refused.status.success());
    assert!(
        text(&refused.stderr).contains("--resume"),
        "{}",
        text(&refused.stderr)
    );
    assert_eq!(records(&dir), before);

    let mut resumed_args = args.to_vec();
    resumed_args.push("--resume");
    let resumed = pvla(&resumed_args);
    assert!(resumed.status.success(), "{}", text(&resumed.stderr));
    let after = records(&dir);
    assert_eq!(
        &after[..before.len()],
        &before[..],
        "recorded episodes are kept as they were"
    );
    let mut keys: Vec<(String, u64)> = after
        .iter()
        .map(|r| {
            (
                r["task"].as_str().unwrap().to_string(),
                r["episode"].as_u64().unwrap(),
            )
        })
        .collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            ("carrot_on_plate".to_string(), 0),
            ("carrot_on_plate".to_string(), 1),
            ("stack_cube".to_string(), 0),
            ("stack_cube".to_string(), 1),
        ]
    );
    let mut statuses = std::collections::BTreeMap::<String, u64>::new();
    for r in &after {
        assert_eq!(r["slots"].as_array().unwrap().len(), 2);
        assert!(dir.join(r["overlay"].as_str().unwrap()).is_file());
        // The planner's answer for every segment the planner executor planned.
        let plans = r["plans"]
            .as_array()
            .expect("a planner executor's record has plans");
        assert_eq!(plans[0]["segment"], "approach", "{r}");
        for p in plans {
            assert!(p["solve_time_s"].as_f64().unwrap() >= 0.0, "{p}");
            *statuses
                .entry(p["status"].as_str().unwrap().to_string())
                .or_default() += 1;
        }
    }
    let stdout = text(&resumed.stdout);
    assert!(
        stdout.contains("Stack") && stdout.contains("Carrot") && stdout.contains("Avg"),
        "{stdout}"
    );
    // The table counts them by status and times them by segment.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes"], 4);
    let total: u64 = statuses.values().sum();
    let row = |label: &str| {
        stdout
            .lines()
            .find(|l| l.starts_with(label))
            .unwrap_or_else(|| panic!("no `{label}` row: {stdout}"))
            .split_whitespace()
            .last()
            .unwrap()
            .to_string()
    };
    assert_eq!(row("planned segments"), total.to_string(), "{stdout}");
    for (status, n) in &statuses {
        assert_eq!(
            row(&format!("  plans: {status}")),
            n.to_string(),
            "{stdout}"
        );
        let in_json: u64 = summary["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["plan_statuses"][status].as_u64().unwrap_or(0))
            .sum();
        assert_eq!(in_json, *n, "{status}");
    }
    assert!(stdout.contains("solve approach (mean)"), "{stdout}");
}

#[test]
fn bad_arguments_and_mismatched_heads_are_errors_naming_them() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    let bad = pvla(&["run", PIPELINE, "--out", dir, "--episodes", "3-1"]);
    assert!(!bad.status.success());
    assert!(
        text(&bad.stderr).contains("--episodes `3-1`"),
        "{}",
        text(&bad.stderr)
    );

    // A pipeline whose OFG heatmap is not the model's.
    let pipeline = out.path().join("wrong_heatmap.toml");
    let base = workspace_root().join(PIPELINE).canonicalize().unwrap();
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n[heads.pick]\nkind = \"ofg\"\nheatmap = [64, 64]\nlora = \"ofg\"\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    let wrong = pvla(&["run", pipeline.to_str().unwrap(), "--out", dir]);
    assert!(!wrong.status.success());
    let err = text(&wrong.stderr);
    assert!(
        err.contains("[heads.pick]") && err.contains("[48, 64]"),
        "{err}"
    );
}

/// `pvla sim targets` writes the WidowX sim's ground truth; `pvla run
/// --targets` reads it instead of the heads (no model loaded): every slot's
/// head is the file's source, its target the file's position, its grasp
/// from perception at the file's point, and the summary says where the
/// points came from. A file without a planned episode is refused before
/// the run starts, naming it.
#[test]
fn a_run_reads_its_slot_points_from_a_targets_file() {
    let out = tempfile::tempdir().unwrap();
    let file = out.path().join("targets.jsonl");
    let file_s = file.to_str().unwrap();
    let made = pvla(&[
        "sim",
        "targets",
        "--tasks",
        "stack_cube",
        "--episodes",
        "1",
        "--out",
        file_s,
    ]);
    assert!(made.status.success(), "{}", text(&made.stderr));
    let line: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&file)
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    let again = pvla(&["sim", "targets", "--tasks", "stack_cube", "--out", file_s]);
    assert!(
        !again.status.success(),
        "an existing file is not overwritten"
    );

    let run = |episodes: &str, dir: &Path| {
        pvla(&[
            "run",
            PIPELINE,
            "--targets",
            file_s,
            "--tasks",
            "stack_cube",
            "--episodes",
            episodes,
            "--out",
            dir.to_str().unwrap(),
            "--quiet",
            "--no-overlays",
        ])
    };
    let dir = out.path().join("run");
    let ran = run("1", &dir);
    assert!(ran.status.success(), "{}", text(&ran.stderr));
    assert!(
        text(&ran.stdout).contains(&format!("slot points from file {file_s}, not the heads")),
        "{}",
        text(&ran.stdout)
    );
    let record = &records(&dir)[0];
    for slot in record["slots"].as_array().unwrap() {
        let name = slot["slot"].as_str().unwrap();
        assert_eq!(slot["head"], line["source"], "{slot}");
        assert_eq!(slot["image_point"], line["slots"][name]["point"], "{slot}");
        assert_eq!(slot["position"], line["slots"][name]["position"], "{slot}");
    }
    let pick = &record["slots"][0];
    assert_eq!(pick["grasp"]["source"], "perception", "{pick}");

    let refused = run("2", &out.path().join("run2"));
    assert!(!refused.status.success());
    let err = text(&refused.stderr);
    assert!(
        err.contains("no line for task `stack_cube` episode 1"),
        "{err}"
    );
    assert!(
        !out.path().join("run2").exists(),
        "a refused run leaves no directory"
    );
}
