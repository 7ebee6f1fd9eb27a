//! Plugins built for real and loaded through the C ABI: the C and Rust
//! reachability examples (behaviour and conformance), and deliberately
//! broken plugins (wrong ABI version, missing symbol, panicking execute,
//! garbage describe, NaN accepted, wrong sha256 pin).
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use std::ffi::{CStr, CString, c_char, c_void};
use std::path::Path;
use std::ptr;

use pvla_conformance::{Case, ConformanceOptions, Verdict};
use pvla_execution::abi::{self, PvlaExecutorVtable, VtableFn};
use pvla_execution::{ExecutionError, Executor};
use pvla_interface::{EpisodeSpec, ExecuteRequest, FailureStage};
use pvla_plugin_host::file_sha256;
use pvla_plugin_host::{PluginExecutor, PluginLibrary};
use serde_json::json;

fn workspace_config() -> serde_json::Value {
    json!({"center": [0.3, 0.0, 0.1], "radius": 0.5})
}

fn options(plugin: &Path) -> ConformanceOptions {
    ConformanceOptions {
        world_config: Some(json!({})),
        ..ConformanceOptions::new(plugin, workspace_config())
    }
}

fn c_reachability() -> std::path::PathBuf {
    support::compile_c_plugin("examples/c-plugin/reachability.c")
}

fn rust_reachability() -> std::path::PathBuf {
    support::build_rust_plugin("pvla-example-reachability")
}

/// A pick and a place request with the place target at `place`.
fn pick_place(executor: &dyn Executor, place: [f64; 3]) -> ExecuteRequest {
    let mut request = pvla_conformance::valid_request(&executor.describe().slots).unwrap();
    assert_eq!(request.targets[1].slot, "place");
    request.targets[1].position = place;
    request
}

/// The behaviour both reachability plugins share, through `dyn Executor`.
fn check_reachability(plugin: &Path, name: &str) {
    let mut executor: Box<dyn Executor> =
        Box::new(PluginExecutor::open(plugin, None, &workspace_config()).unwrap());
    assert_eq!(executor.describe().name, name);
    let slots: Vec<_> = executor
        .describe()
        .slots
        .into_iter()
        .map(|s| s.slot)
        .collect();
    assert_eq!(slots, ["pick", "place"]);
    executor
        .reset(&EpisodeSpec {
            task: "spoon_on_towel".into(),
            episode: 3,
            seed: None,
        })
        .unwrap();

    let inside = pick_place(executor.as_ref(), [0.5, 0.2, 0.1]);
    let outcome = executor.execute(&inside).unwrap();
    assert!(outcome.done && outcome.commands.is_empty(), "{outcome:?}");
    assert!(outcome.failure.is_none());

    // 0.3 + 0.51 along x: just outside the 0.5 m sphere.
    let outside = pick_place(executor.as_ref(), [0.81, 0.0, 0.1]);
    let outcome = executor.execute(&outside).unwrap();
    assert!(outcome.done);
    let failure = outcome.failure.unwrap();
    assert_eq!(failure.stage, FailureStage::Planning);
    assert!(
        failure.reason.contains("place target"),
        "{}",
        failure.reason
    );
    assert!(failure.reason.contains("0.5100 m"), "{}", failure.reason);

    let mut missing_place = inside.clone();
    missing_place.targets.truncate(1);
    let err = executor.execute(&missing_place).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::InvalidRequest(m) if m.contains("no `place` target")),
        "{err}"
    );

    for (config, expected) in [
        (json!({}), "center"),
        (json!({"center": [0.0, 0.0], "radius": 1.0}), "center"),
        (json!({"center": [0.0, 0.0, 0.0], "radius": -1.0}), "radius"),
        (
            json!({"center": [0.0, 0.0, 0.0], "radius": "far"}),
            "radius",
        ),
        (
            json!({"center": [0.0, 0.0, 0.0], "radius": 1.0, "speed": 2}),
            "speed",
        ),
    ] {
        let err = PluginExecutor::open(plugin, None, &config).err().unwrap();
        assert!(
            matches!(&err, ExecutionError::InvalidConfig(m) if m.contains(expected)),
            "config {config}: {err}"
        );
    }
}

#[test]
fn c_plugin_reaches_inside_its_sphere_only() {
    check_reachability(&c_reachability(), "reachability-c");
}

#[test]
fn rust_plugin_reaches_inside_its_sphere_only() {
    check_reachability(&rust_reachability(), "reachability-rust");
}

#[test]
fn c_plugin_passes_conformance() {
    let plugin = c_reachability();
    let opts = options(&plugin);
    let report = opts.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(report.results.len(), Case::EXECUTOR.len());
}

#[test]
fn rust_plugin_passes_conformance_as_executor_and_world() {
    let plugin = rust_reachability();
    let opts = options(&plugin);
    let report = opts.run();
    assert!(report.passed(), "\n{}", report.table());
    assert_eq!(
        report.results.len(),
        Case::EXECUTOR.len() + Case::WORLD.len(),
        "\n{}",
        report.table()
    );
}

/// Calls the C plugin's `create` with raw text, returning the status and
/// the message (or destroying the handle).
fn raw_create(vtable: &PvlaExecutorVtable, text: &[u8]) -> (i32, String) {
    let text = CString::new(text).unwrap();
    let mut handle: *mut c_void = ptr::null_mut();
    let mut error: *mut c_char = ptr::null_mut();
    // SAFETY: the vtable of a plugin that is never unloaded; live out pointers.
    let status = unsafe { (vtable.create.unwrap())(text.as_ptr(), &mut handle, &mut error) };
    if status == abi::PVLA_STATUS_OK {
        // SAFETY: a handle from create.
        unsafe { (vtable.destroy.unwrap())(handle) };
        return (status, String::new());
    }
    assert!(
        !error.is_null(),
        "status {status} without a message for {text:?}"
    );
    // SAFETY: the plugin's NUL-terminated message, then freed by the plugin.
    let message = unsafe { CStr::from_ptr(error) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: `error` came from this plugin's `create` and is freed once.
    unsafe { (vtable.free_string.unwrap())(error) };
    (status, message)
}

#[test]
fn c_plugin_config_parser_refuses_malformed_text() {
    let plugin = c_reachability();
    // SAFETY: the library is leaked below, as the host does.
    let library = Box::leak(Box::new(
        unsafe { libloading::Library::new(&plugin) }.unwrap(),
    ));
    // SAFETY: the header's signature.
    let vtable = unsafe {
        let f = library.get::<VtableFn>(b"pvla_executor_vtable").unwrap();
        &*f()
    };
    let valid = br#"{"center": [0.3, -0.1, 1e-1], "radius": 0.5}"#;
    assert_eq!(raw_create(vtable, valid).0, abi::PVLA_STATUS_OK);
    for (bad, expected) in [
        (&b""[..], "expected a JSON object"),
        (b"{", "expected a key string"),
        (b"[1, 2]", "expected a JSON object"),
        (
            br#"{"center": [0, 0, 0], "radius": NaN}"#,
            "expected a number",
        ),
        (
            br#"{"center": [0, 0, 0], "radius": 1e999}"#,
            "out of the range",
        ),
        (
            br#"{"center": [0, 0, 0], "radius": +1}"#,
            "expected a number",
        ),
        (br#"{"center": [0, 0, 0], "radius": 1.}"#, "decimal point"),
        (
            br#"{"center": [0, 0, 0, 0], "radius": 1}"#,
            "after 3 numbers",
        ),
        (
            br#"{"center": [0, 0, 0], "radius": 1, "radius": 2}"#,
            "duplicate key `radius`",
        ),
        (
            br#"{"center": [0, 0, 0], "radius": 1} trailing"#,
            "after the object",
        ),
        (
            br#"{"centre": [0, 0, 0], "radius": 1}"#,
            "unknown key `centre`",
        ),
        (br#"{"center": [0, 0, 0]}"#, "missing `radius`"),
        (br#"{"center": [0, 0, 0], "radius": 0}"#, "must be > 0"),
        (
            br#"{"center": [0, 0, 0], "radius": 1"#,
            "expected ',' or '}'",
        ),
        (br#"{"cen"#, "unterminated key"),
    ] {
        let (status, message) = raw_create(vtable, bad);
        assert_eq!(status, abi::PVLA_STATUS_INVALID_CONFIG, "{message}");
        assert!(
            message.contains(expected),
            "{:?}: {message:?} lacks {expected:?}",
            String::from_utf8_lossy(bad)
        );
    }
    // Every truncation and every one-byte corruption of the valid config is
    // either still a valid config or refused with a message; none crashes.
    let mut accepted = 0;
    for end in 0..valid.len() {
        if raw_create(vtable, &valid[..end]).0 == abi::PVLA_STATUS_OK {
            accepted += 1;
        }
    }
    assert_eq!(accepted, 0, "a truncated config was accepted");
    for at in 0..valid.len() {
        for byte in [
            b'"', b'{', b'}', b'[', b',', b':', b'-', b'e', b'x', 0x7f, 0xff,
        ] {
            let mut corrupted = valid.to_vec();
            corrupted[at] = byte;
            let (status, message) = raw_create(vtable, &corrupted);
            assert!(
                status == abi::PVLA_STATUS_OK || !message.is_empty(),
                "corruption at {at} with {byte:#x}"
            );
        }
    }
}

#[test]
fn wrong_abi_version_is_refused_with_both_versions() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/wrong_abi.c");
    let err = PluginLibrary::load(&plugin, None).unwrap_err();
    let message = err.to_string();
    assert!(
        matches!(
            err,
            ExecutionError::AbiMismatch {
                plugin: 1,
                host: abi::PVLA_EXECUTOR_ABI_VERSION,
                ..
            }
        ),
        "{message}"
    );
    assert!(
        message.contains("version 1,")
            && message.contains(&format!("version {}", abi::PVLA_EXECUTOR_ABI_VERSION)),
        "{message}"
    );
}

#[test]
fn missing_symbol_is_named() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/missing_vtable.c");
    let err = PluginLibrary::load(&plugin, None).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::MissingSymbol { symbol, .. } if symbol == "pvla_executor_vtable"),
        "{err}"
    );
    assert!(err.to_string().contains("`pvla_executor_vtable`"), "{err}");
}

#[test]
fn panic_in_execute_is_an_error_and_the_host_goes_on() {
    let plugin = support::build_rust_plugin("pvla-test-panicking-plugin");
    let library = PluginLibrary::load(&plugin, None).unwrap();
    let mut executor = library.create(&json!({})).unwrap();
    let request = pvla_conformance::valid_request(&executor.describe().slots).unwrap();
    let err = executor.execute(&request).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Internal { message, .. }
            if message.contains("panicked in execute: deliberate panic while executing 1 targets")),
        "{err}"
    );
    // The panicked handle is poisoned; a new one from the same library works.
    let err = executor.execute(&request).unwrap_err().to_string();
    assert!(err.contains("panicked earlier"), "{err}");
    let mut fresh = library.create(&json!({})).unwrap();
    assert_eq!(fresh.describe().name, "panicking");
    fresh
        .reset(&EpisodeSpec {
            task: "t".into(),
            episode: 0,
            seed: None,
        })
        .unwrap();
}

#[test]
fn garbage_describe_is_an_error_showing_the_text() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/garbage_describe.c");
    let err = PluginExecutor::open(&plugin, None, &json!({}))
        .err()
        .unwrap();
    let message = err.to_string();
    assert!(
        matches!(
            err,
            ExecutionError::PluginProtocol {
                function: "describe",
                ..
            }
        ),
        "{message}"
    );
    assert!(message.contains("not an ExecutorDescription"), "{message}");
    assert!(message.contains("slots: [pick]"), "{message}");
}

#[test]
fn nan_targets_are_refused_by_the_host_and_flagged_by_conformance() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/accepts_nan.c");
    let mut executor = PluginExecutor::open(&plugin, None, &json!({})).unwrap();
    let mut request = pvla_conformance::valid_request(&executor.describe().slots).unwrap();
    assert!(executor.execute(&request).unwrap().done);
    request.targets[0].position[1] = f64::NAN;
    let err = executor.execute(&request).unwrap_err();
    // Refused by the host (no "plugin `...`" prefix): the plugin would have
    // reported success.
    assert!(
        matches!(&err, ExecutionError::InvalidRequest(m) if m == "slot `pick` position[1] is NaN"),
        "{err}"
    );

    let mut opts = options(&plugin);
    opts.config = json!({});
    let report = opts.run();
    let failed: Vec<Case> = report
        .results
        .iter()
        .filter(|r| !r.ok())
        .map(|r| r.case)
        .collect();
    assert_eq!(
        failed,
        [
            Case::CreateNonObjectConfig,
            Case::CreateUnknownKey,
            Case::ExecuteUnreachable,
            Case::ExecuteNanPosition,
            Case::ExecuteInfinitePosition,
            Case::ExecuteNanImagePoint,
            Case::ExecuteInfiniteOrientation,
            Case::ExecuteNanHeatmap,
            Case::ExecuteNanWaypoint,
            Case::ExecuteNanGrasp,
            Case::ExecuteAfterRefusal,
        ],
        "\n{}",
        report.table()
    );
    assert!(
        report
            .table()
            .contains("executed a request with slot `pick` position[0] = NaN")
    );
}

#[test]
fn an_invalid_stage_on_the_failure_path_fails_conformance() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/bad_failure_stage.c");
    let mut opts = options(&plugin);
    opts.config = json!({});
    let report = opts.run();
    let verdict = |case: Case| {
        let r = report.results.iter().find(|r| r.case == case).unwrap();
        (r.verdict, r.detail.clone())
    };
    // The success path is clean: only the failure path shows the defect.
    assert_eq!(
        verdict(Case::ExecuteValid).0,
        Verdict::Pass,
        "\n{}",
        report.table()
    );
    assert_eq!(
        verdict(Case::CreateUnknownKey).0,
        Verdict::Pass,
        "\n{}",
        report.table()
    );
    let (unreachable, detail) = verdict(Case::ExecuteUnreachable);
    assert_eq!(unreachable, Verdict::Fail, "\n{}", report.table());
    assert!(detail.contains("reach"), "{detail}");
    let (skipped, detail) = verdict(Case::ExecuteFailureConfig);
    assert_eq!(skipped, Verdict::Skip, "{detail}");
    assert!(detail.contains("--failure-config"), "{detail}");

    opts.failure_config = Some(json!({"always_fail": true}));
    let result = pvla_conformance::run_case(Case::ExecuteFailureConfig, &opts);
    assert_eq!(result.verdict, Verdict::Fail, "{}", result.detail);
    assert!(result.detail.contains("reach"), "{}", result.detail);
}

#[test]
fn a_planner_that_fails_far_targets_passes_the_failure_path_cases() {
    let plugin = c_reachability();
    let mut opts = options(&plugin);
    let result = pvla_conformance::run_case(Case::ExecuteUnreachable, &opts);
    assert_eq!(result.verdict, Verdict::Pass, "{}", result.detail);
    // A radius that excludes the valid request's targets makes every episode fail.
    opts.failure_config = Some(json!({"center": [0.3, 0.0, 0.1], "radius": 0.01}));
    let result = pvla_conformance::run_case(Case::ExecuteFailureConfig, &opts);
    assert_eq!(result.verdict, Verdict::Pass, "{}", result.detail);
    assert!(result.detail.contains("gave up"), "{}", result.detail);
}

#[test]
fn the_unknown_key_case_needs_an_accepted_base_config() {
    let plugin = c_reachability();
    let mut opts = options(&plugin);
    // Refused for its own sake (no radius): a refusal of it plus the unknown
    // key would show nothing about unknown keys.
    opts.config = json!({"center": [0.3, 0.0, 0.1]});
    let result = pvla_conformance::run_case(Case::CreateUnknownKey, &opts);
    assert_eq!(result.verdict, Verdict::Fail, "{}", result.detail);
    assert!(
        result.detail.contains("the base config") && result.detail.contains("is refused"),
        "{}",
        result.detail
    );
}

#[test]
fn contradictory_steps_are_refused_by_the_host() {
    let plugin = support::compile_c_plugin("crates/test-support/plugins/contradictory_outcome.c");
    let mut executor = PluginExecutor::open(&plugin, None, &json!({})).unwrap();
    let mut request = pvla_conformance::valid_request(&executor.describe().slots).unwrap();
    let err = executor.execute(&request).unwrap_err().to_string();
    assert!(err.contains("broke the ABI in `execute`"), "{err}");
    assert!(err.contains("but done is false"), "{err}");
    request.targets[0].position[0] = -0.1;
    let err = executor.execute(&request).unwrap_err().to_string();
    assert!(err.contains("timings.planning_s is -0.5"), "{err}");
}

#[test]
fn a_plugin_executor_moves_to_another_thread() {
    let mut executor = PluginExecutor::open(&c_reachability(), None, &workspace_config()).unwrap();
    let request = pick_place(&executor, [0.4, 0.1, 0.1]);
    let outcome = std::thread::spawn(move || executor.execute(&request))
        .join()
        .unwrap()
        .unwrap();
    assert!(outcome.done && outcome.failure.is_none());
}

#[test]
fn sha256_pin_is_enforced() {
    let plugin = c_reachability();
    let actual = file_sha256(&plugin).unwrap();
    let library = PluginLibrary::load(&plugin, Some(&actual.to_uppercase())).unwrap();
    assert_eq!(library.sha256(), actual);

    let wrong = "0".repeat(64);
    let err = PluginLibrary::load(&plugin, Some(&wrong)).unwrap_err();
    let message = err.to_string();
    assert!(
        matches!(err, ExecutionError::HashMismatch { .. }),
        "{message}"
    );
    assert!(
        message.contains(&wrong) && message.contains(&actual),
        "{message}"
    );

    let err = PluginLibrary::load(&plugin, Some("abc")).unwrap_err();
    assert!(err.to_string().contains("\"abc\" for"), "{err}");
}

#[test]
fn a_missing_file_is_a_load_error_naming_it() {
    let err = PluginLibrary::load(Path::new("/nonexistent/libnothing.so"), None).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::PluginLoad { path, .. } if path.ends_with("libnothing.so")),
        "{err}"
    );
}
