//! `pvla serve-*` children for the CLI's tests: started in the workspace
//! root on a free loopback endpoint, ready once they print `serving`, killed
//! on drop.

#![allow(dead_code)] // each test binary uses part of this module

pub use pvla_test_support::free_endpoint;
use std::path::Path;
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

    /// Kills the server now, as a crash would.
    pub fn kill(self) {
        self.0.kill();
    }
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
