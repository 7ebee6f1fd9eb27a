//! `pvla plugin check` and `pvla plugins` run as a user runs them, on plugins
//! built for real, and `pvla plugin check-remote` on a world served by
//! `pvla serve-world` over Zenoh on loopback.
#![allow(clippy::unwrap_used)]

mod served;
use pvla_test_support as support;

use std::path::Path;
use std::process::{Command, Output};

const WORKSPACE_CONFIG: &str = r#"{"center": [0.3, 0.0, 0.1], "radius": 0.5}"#;

fn pvla(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pvla"))
        .args(args)
        .output()
        .expect("run pvla")
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The table row of `case`.
fn row<'a>(table: &'a str, case: &str) -> &'a str {
    table
        .lines()
        .find(|l| l.split_whitespace().next() == Some(case))
        .unwrap_or_else(|| panic!("no row {case} in\n{table}"))
}

fn check_passes(plugin: &Path, cases: usize) {
    let output = pvla(&[
        "plugin",
        "check",
        plugin.to_str().unwrap(),
        "--config",
        WORKSPACE_CONFIG,
        "--world-config",
        "{}",
        // A sphere too small to hold the conformance targets: every episode fails.
        "--failure-config",
        r#"{"center": [0.3, 0.0, 0.1], "radius": 0.01}"#,
    ]);
    let table = stdout(&output);
    assert!(
        output.status.success(),
        "{table}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        table.contains(&format!(
            "{cases} cases, {cases} passed, 0 skipped, 0 failed"
        )),
        "{table}"
    );
    assert!(
        row(&table, "execute_nan_position").contains("pass"),
        "{table}"
    );
}

#[test]
fn the_c_plugin_passes_plugin_check() {
    check_passes(
        &support::compile_c_plugin("examples/c-plugin/reachability.c"),
        18,
    );
}

#[test]
fn the_rust_plugin_passes_plugin_check() {
    // The example exports an executor and a point-mass world: both suites.
    check_passes(&support::build_rust_plugin("pvla-example-reachability"), 28);
}

#[test]
fn a_crashing_plugin_is_reported_and_the_checker_survives() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/crashes_in_execute.c");
    let output = pvla(&["plugin", "check", plugin.to_str().unwrap()]);
    let table = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{table}");
    assert!(row(&table, "describe").contains("pass"), "{table}");
    // abort() raises SIGABRT (6).
    let crashed = row(&table, "execute_valid");
    assert!(
        crashed.contains("FAIL") && crashed.contains("crashed: killed by signal 6"),
        "{table}"
    );
    assert!(row(&table, "destroy").contains("crashed"), "{table}");
    assert!(table.contains("18 cases"), "{table}");
    assert!(
        row(&table, "execute_failure_config").contains("skip"),
        "{table}"
    );
}

/// A plugin's own `raise(SIGSEGV)` kills its case: the signal is not
/// swallowed by a handler of the runtime and the call does not pass.
#[test]
fn a_raised_sigsegv_fails_its_case() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/raises_sigsegv.c");
    let output = pvla(&["plugin", "check", plugin.to_str().unwrap()]);
    let table = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{table}");
    let crashed = row(&table, "execute_valid");
    assert!(
        crashed.contains("FAIL") && crashed.contains("killed by signal 11"),
        "{table}"
    );
}

#[test]
fn a_hanging_plugin_is_killed_and_reported() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/hangs_in_execute.c");
    let output = pvla(&[
        "plugin",
        "check",
        plugin.to_str().unwrap(),
        "--timeout-s",
        "1",
    ]);
    let table = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{table}");
    assert!(row(&table, "reset").contains("pass"), "{table}");
    assert!(
        row(&table, "execute_valid").contains("timed out after 1 s and was killed"),
        "{table}"
    );
}

#[test]
fn a_wrong_abi_version_fails_the_check_with_both_versions() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/wrong_abi.c");
    let output = pvla(&["plugin", "check", plugin.to_str().unwrap()]);
    let table = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{table}");
    let abi = row(&table, "abi_version");
    assert!(
        abi.contains("version 1")
            && abi.contains(&format!(
                "version {}",
                pvla_execution::abi::PVLA_EXECUTOR_ABI_VERSION
            )),
        "{table}"
    );
    assert!(row(&table, "execute_valid").contains("not run"), "{table}");
}

#[test]
fn a_bad_config_argument_is_a_usage_error() {
    let output = pvla(&["plugin", "check", "/nonexistent.so", "--config", "{radius"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--config \"{radius\" is not JSON"));
}

#[test]
fn plugins_describes_the_pipeline_executor() {
    let plugin = support::compile_c_plugin("examples/c-plugin/reachability.c");
    let sha256 = sha256sum(&plugin);
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(&plugin, dir.path().join("libreach.so")).unwrap();
    // The plugin path is relative to the file; the child pins the hash and
    // keeps the parent's config.
    // The full pipeline of the example, with its executor replaced.
    let example = support::workspace_root().join("examples/bridge_widowx.toml");
    std::fs::write(
        dir.path().join("base.toml"),
        format!(
            "extends = {:?}\n[executor]\nplugin = \"libreach.so\"\nconfig = {{ center = [0.3, 0.0, 0.1], radius = 0.5 }}\n",
            example.to_str().unwrap()
        ),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("pinned.toml"),
        format!(
            "extends = \"base.toml\"\n[executor]\nplugin = \"libreach.so\"\nsha256 = \"{sha256}\"\n"
        ),
    )
    .unwrap();
    let output = pvla(&[
        "plugins",
        "--pipeline",
        dir.path().join("pinned.toml").to_str().unwrap(),
    ]);
    let text = stdout(&output);
    assert!(output.status.success(), "{text}");
    assert!(text.contains("built-in executors:"), "{text}");
    assert!(
        text.contains("reachability-c 0.1.0; slots pick:point, place:point"),
        "{text}"
    );
    assert!(text.contains(&sha256), "{text}");

    std::fs::write(
        dir.path().join("wrong.toml"),
        format!(
            "extends = \"base.toml\"\n[executor]\nplugin = \"libreach.so\"\nsha256 = \"{}\"\n",
            "a".repeat(64)
        ),
    )
    .unwrap();
    let output = pvla(&[
        "plugins",
        "--pipeline",
        dir.path().join("wrong.toml").to_str().unwrap(),
    ]);
    let text = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{text}");
    assert!(text.contains("does not match its pinned sha256"), "{text}");
}

fn sha256sum(path: &Path) -> String {
    let output = Command::new("sha256sum")
        .arg(path)
        .output()
        .expect("sha256sum");
    String::from_utf8_lossy(&output.stdout)
        .split_whitespace()
        .next()
        .unwrap()
        .to_string()
}

/// In process, `--timeout-s` still holds: the hung case is reported by
/// name and the check stops with a failure.
#[test]
fn in_process_honours_the_timeout() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/hangs_in_execute.c");
    let output = pvla(&[
        "plugin",
        "check",
        plugin.to_str().unwrap(),
        "--in-process",
        "--timeout-s",
        "1",
    ]);
    let text = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{text}");
    assert!(
        row(&text, "execute_valid").contains("timed out after 1 s in process"),
        "{text}"
    );
}

/// An in-process crash leaves the name of the case that crashed.
#[test]
fn an_in_process_crash_names_its_case() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/crashes_in_execute.c");
    let output = pvla(&["plugin", "check", plugin.to_str().unwrap(), "--in-process"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.trim_end().ends_with("case execute_valid ..."),
        "{stderr}"
    );
}

/// A malformed `--sha256` is a usage error, not a table of failures.
#[test]
fn a_malformed_sha256_is_a_usage_error() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/crashes_in_execute.c");
    let output = pvla(&[
        "plugin",
        "check",
        plugin.to_str().unwrap(),
        "--sha256",
        "abc",
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--sha256 must be 64 hex digits"));
    assert!(stdout(&output).is_empty());
}

/// A file that is no shared library is reported with the system's reason.
#[test]
fn dlopen_failures_carry_the_system_reason() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("libnot_a_plugin.so");
    std::fs::write(
        &path,
        "this is a text file, not an ELF shared object\n".repeat(4),
    )
    .unwrap();
    let output = pvla(&["plugin", "check", path.to_str().unwrap()]);
    let table = stdout(&output);
    assert_eq!(output.status.code(), Some(1), "{table}");
    assert!(
        row(&table, "abi_version").contains("invalid ELF header"),
        "{table}"
    );
}

/// The world cases over a transport: the widowx-sim world served in its own
/// process passes all six (its server refuses the NaN command the checker
/// sends past the client's own checks); a key nobody serves fails
/// `world_describe` by name and runs nothing else.
#[test]
fn check_remote_passes_a_served_world_and_fails_an_absent_one() {
    let endpoint = served::free_endpoint();
    let _world = served::Served::widowx_world("pvla/world/sim", &endpoint);
    let out = pvla(&[
        "plugin",
        "check-remote",
        "pvla/world/sim",
        "--connect",
        &endpoint,
    ]);
    let table = stdout(&out);
    assert!(
        out.status.success(),
        "{table}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        table.contains("6 cases, 6 passed, 0 skipped, 0 failed"),
        "{table}"
    );
    assert!(
        row(&table, "world_apply_refused").contains("refused"),
        "{table}"
    );
    assert!(
        row(&table, "world_evaluate").contains("not a success"),
        "{table}"
    );

    let out = pvla(&[
        "plugin",
        "check-remote",
        "pvla/world/nobody",
        "--connect",
        &endpoint,
        "--timeout-ms",
        "500",
    ]);
    let table = stdout(&out);
    assert_eq!(out.status.code(), Some(1), "{table}");
    assert!(row(&table, "world_describe").contains("FAIL"), "{table}");
    assert!(
        row(&table, "world_describe").contains("pvla/world/nobody"),
        "{table}"
    );
    assert!(row(&table, "world_reset").contains("not run"), "{table}");

    let out = pvla(&["plugin", "check-remote", "pvla/executor/planner"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("pvla/world/"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
