//! `pvla serve-*` children for the CLI's tests: started in the workspace
//! root on a free loopback endpoint, ready once they print `serving`, killed
//! on drop.

#![allow(dead_code, unused_imports)] // each test binary uses part of this module

pub use pvla_test_support::free_endpoint;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use pvla_test_support::Announced;
use std::time::{Duration, Instant};

/// The `pvla` binary under test, run in the workspace root.
pub fn pvla() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pvla"));
    c.current_dir(super::support::workspace_root());
    c
}

/// A `pvla serve-*` child, killed on drop.
pub struct Served(Announced);

impl Served {
    /// Starts `pvla <args>` and waits for its `serving ...` line.
    pub fn start(args: &[&str]) -> Served {
        let mut command = pvla();
        command.args(args).stderr(Stdio::null());
        Served(Announced::start(command, "serving "))
    }

    /// `pvla serve-world --world widowx-sim` on `key`, listening on `endpoint`.
    pub fn widowx_world(key: &str, endpoint: &str) -> Served {
        Served::start(&[
            "serve-world",
            "--world",
            "widowx-sim",
            "--key",
            key,
            "--listen",
            endpoint,
        ])
    }

    /// `pvla serve-executor --executor EXECUTOR` (a built-in's name or a
    /// plugin's path) on `key`, listening on `endpoint`.
    pub fn executor(executor: &str, key: &str, endpoint: &str) -> Served {
        Served::start(&[
            "serve-executor",
            "--executor",
            executor,
            "--key",
            key,
            "--listen",
            endpoint,
        ])
    }

    /// Kills the server now, as a crash would.
    pub fn kill(self) {
        self.0.kill();
    }
}

/// Writes `dir/<name>.toml`: the workspace's `example` extended by
/// `sections` and a `[run]` of `episodes` carrot-on-plate episodes written to
/// `dir/<name>`. Returns the pipeline file and the run directory.
pub fn pipeline_extending(
    dir: &Path,
    name: &str,
    example: &str,
    sections: &str,
    episodes: usize,
) -> (PathBuf, PathBuf) {
    let example = super::support::workspace_root().join(example);
    let out = dir.join(name);
    let pipeline = dir.join(format!("{name}.toml"));
    let text = format!(
        "extends = {:?}\n{sections}\n[run]\ntasks = [\"carrot_on_plate\"]\nepisodes = {episodes}\noutput = {:?}\n",
        example.to_str().unwrap(),
        out.to_str().unwrap()
    );
    std::fs::write(&pipeline, text).unwrap();
    (pipeline, out)
}

/// `pvla run PIPELINE --quiet --no-overlays` to its end: its stdout, after
/// asserting it succeeded.
pub fn run_quietly(pipeline: &Path) -> String {
    let output = pvla()
        .args([
            "run",
            pipeline.to_str().unwrap(),
            "--quiet",
            "--no-overlays",
        ])
        .output()
        .unwrap();
    succeeded(pipeline, output)
}

/// `pvla run PIPELINE --no-overlays` in the background, its output piped.
pub fn spawn_run(pipeline: &Path) -> Child {
    pvla()
        .args(["run", pipeline.to_str().unwrap(), "--no-overlays"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits for a run from [`spawn_run`]: its stdout, after asserting it
/// succeeded.
pub fn finish(pipeline: &Path, run: Child) -> String {
    succeeded(pipeline, run.wait_with_output().unwrap())
}

fn succeeded(pipeline: &Path, output: std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    assert!(
        output.status.success(),
        "{}: {stdout}\n{}",
        pipeline.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

/// A record's failure reason; empty for a success.
pub fn failure_reason(record: &serde_json::Value) -> String {
    record["failure"]["reason"]
        .as_str()
        .unwrap_or("")
        .to_string()
}

/// Asserts the log holds episodes `0..episodes`, each once, in plan order.
pub fn assert_each_episode_once(records: &[serde_json::Value], episodes: u64) {
    let indices: Vec<u64> = records
        .iter()
        .map(|r| r["episode"].as_u64().unwrap())
        .collect();
    assert_eq!(
        indices,
        (0..episodes).collect::<Vec<u64>>(),
        "lost or duplicated"
    );
}

/// Asserts the table's `of which unreachable` row counts `expected`.
pub fn assert_unreachable_row(stdout: &str, expected: usize) {
    let row = stdout
        .lines()
        .find(|l| l.starts_with("  of which unreachable"))
        .unwrap_or_else(|| panic!("no unreachable row in\n{stdout}"));
    assert!(
        row.trim_end().ends_with(&expected.to_string()),
        "{row} vs {expected}"
    );
}

/// The episode records a run has appended so far.
pub fn recorded(log: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Waits until the log holds at least `n` records (or the run ended).
pub fn wait_for_records(log: &Path, n: usize, run: &mut Child) {
    wait_until(log, run, &format!("record {n}"), |records| {
        records.len() >= n
    });
}

/// Waits until the log holds more than `after` records and one of those
/// later records failed for a reason containing `reason`. A test that kills a
/// server keeps it dead until this returns: restarted at once, the server can
/// be back before the run's next call, and no episode meets it dead.
pub fn wait_for_failure(log: &Path, after: usize, reason: &str, run: &mut Child) {
    wait_until(log, run, &format!("a failure '{reason}'"), |records| {
        records.iter().skip(after).any(|r| {
            r["failure"]["reason"]
                .as_str()
                .is_some_and(|why| why.contains(reason))
        })
    });
}

fn wait_until(
    log: &Path,
    run: &mut Child,
    what: &str,
    done: impl Fn(&[serde_json::Value]) -> bool,
) {
    let started = Instant::now();
    loop {
        let records = recorded(log);
        if done(&records) {
            return;
        }
        assert!(
            run.try_wait().unwrap().is_none(),
            "the run ended after {} records, before {what}",
            records.len()
        );
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "no {what} after 10 min ({} records)",
            records.len()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
