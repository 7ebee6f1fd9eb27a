//! `pvla check` as a user runs it: the built binary on the example pipelines,
//! on valid fixtures, and on every broken pipeline in
//! `tests/fixtures/bad_pipelines/`.
//!
//! Each broken fixture states what it expects in its first line:
//! `# expect-error: <file>:<line>:<column> <message substring>`, the file
//! relative to the fixture directory (an error may lie in a base the fixture
//! extends). The binary runs in that directory, so the paths it prints are
//! those of the expectation.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sha2::{Digest, Sha256};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn pvla(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pvla"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the pvla binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

struct Expectation {
    location: String,
    message: String,
}

fn expectation(path: &Path) -> Expectation {
    let source = std::fs::read_to_string(path).unwrap();
    let line = source.lines().next().unwrap_or("");
    let rest = line.strip_prefix("# expect-error: ").unwrap_or_else(|| {
        panic!(
            "{} does not open with `# expect-error: <file>:<line>:<col> <message>`",
            path.display()
        )
    });
    let (location, message) = rest.split_once(' ').unwrap_or((rest, ""));
    Expectation {
        location: location.to_string(),
        message: message.to_string(),
    }
}

#[test]
fn every_bad_pipeline_fails_at_its_place() {
    let dir = workspace_root().join("tests/fixtures/bad_pipelines");
    let mut fixtures: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    fixtures.sort();
    assert!(fixtures.len() >= 12, "only {} bad fixtures", fixtures.len());
    let mut failures = Vec::new();
    for path in &fixtures {
        let name = path.file_name().unwrap().to_str().unwrap();
        let expected = expectation(path);
        let out = pvla(&dir, &["check", name]);
        let stderr = text(&out.stderr);
        // miette prints the place as `[file:line:column]` above the line.
        let location = format!("[{}]", expected.location);
        if out.status.success() {
            failures.push(format!("{name}: exited 0\n{}", text(&out.stdout)));
        } else if out.status.code() != Some(1) {
            failures.push(format!(
                "{name}: exit status {:?}, not 1",
                out.status.code()
            ));
        } else if !stderr.contains(&location) {
            failures.push(format!("{name}: no `{location}` in\n{stderr}"));
        } else if !stderr.contains(&expected.message) {
            failures.push(format!("{name}: no `{}` in\n{stderr}", expected.message));
        } else if !stderr.contains('│') || !stderr.contains('─') {
            failures.push(format!("{name}: no source line with a caret in\n{stderr}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// The base the bad fixtures extend is itself valid, so each fixture fails
/// for the one thing it changes.
#[test]
fn the_base_of_the_bad_fixtures_is_valid() {
    let dir = workspace_root().join("tests/fixtures/bad_pipelines/bases");
    let out = pvla(&dir, &["check", "base.toml"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

/// A pipeline next to the bad fixtures' base, with an executor plugin.
fn plugin_pipeline(dir: &Path, plugin: &Path, sha256: Option<&str>) -> PathBuf {
    let base = workspace_root().join("tests/fixtures/bad_pipelines/bases/base.toml");
    let pin = sha256
        .map(|h| format!("sha256 = {h:?}\n"))
        .unwrap_or_default();
    let path = dir.join(format!(
        "{}.toml",
        plugin.file_stem().unwrap().to_string_lossy()
    ));
    std::fs::write(
        &path,
        format!(
            "extends = {:?}\n\n[executor]\nplugin = {:?}\n{pin}\n[transport]\nkind = \"local\"\n",
            base.to_str().unwrap(),
            plugin.to_str().unwrap()
        ),
    )
    .unwrap();
    path
}

fn sha256_hex(path: &Path) -> String {
    Sha256::digest(std::fs::read(path).unwrap())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A real executor plugin, pinned by its hash, is loaded, described and
/// agreed with the world and the contract.
#[test]
fn a_plugin_with_its_pinned_hash_passes() {
    let plugin = support::compile_c_plugin("examples/c-plugin/cartesian_pick_place.c");
    let dir = tempfile::tempdir().unwrap();
    let pipeline = plugin_pipeline(dir.path(), &plugin, Some(&sha256_hex(&plugin)));
    let out = pvla(dir.path(), &["check", pipeline.to_str().unwrap()]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        stdout.contains("described: `cartesian-pick-place-c`"),
        "{stdout}"
    );
    assert!(stdout.contains("described: `widowx-sim`"), "{stdout}");
}

/// Plugins that `pvla run` refuses when it loads them are refused by
/// `pvla check` too, at the plugin's line, with the host's reason.
#[test]
fn plugins_that_cannot_be_loaded_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for (source, reason) in [
        (
            "crates/test-support/plugins/missing_vtable.c",
            "does not export `pvla_executor_vtable`",
        ),
        (
            "crates/test-support/plugins/wrong_abi.c",
            "executor ABI version",
        ),
        (
            "crates/test-support/plugins/null_entry.c",
            "vtable entry `reset` is NULL",
        ),
        ("crates/test-support/plugins/crashes_in_create.c", "signal"),
    ] {
        let plugin = support::compile_c_plugin(source);
        let pipeline = plugin_pipeline(dir.path(), &plugin, None);
        let out = pvla(dir.path(), &["check", pipeline.to_str().unwrap()]);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{source}: {stderr}");
        let at = format!("{}:4:10]", pipeline.file_name().unwrap().to_string_lossy());
        assert!(stderr.contains(&at), "{source}: no `{at}` in\n{stderr}");
        assert!(
            stderr.contains(reason),
            "{source}: no `{reason}` in\n{stderr}"
        );
    }
}

/// `pvla check` and `pvla run` agree on every fixture: a pipeline `check`
/// refuses, `run` refuses at the same place before it records an episode; a valid one with a component `check` could not reach is one
/// that `run` stops at for the same reason.
#[test]
fn check_and_run_agree_on_every_fixture() {
    let root = workspace_root();
    let out_dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for folder in ["bad_pipelines", "good_pipelines"] {
        let dir = root.join("tests/fixtures").join(folder);
        let mut fixtures: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        fixtures.sort();
        for path in fixtures {
            let name = path.file_name().unwrap().to_str().unwrap();
            let run_out = out_dir.path().join(name);
            let check = pvla(&dir, &["check", name]);
            let run = pvla(
                &dir,
                &[
                    "run",
                    name,
                    "--out",
                    run_out.to_str().unwrap(),
                    "--quiet",
                    "--no-overlays",
                ],
            );
            let run_err = text(&run.stderr);
            if check.status.success() {
                let stdout = text(&check.stdout);
                assert!(
                    stdout.contains("not reachable, not checked"),
                    "{name}: valid with every component reached; this test runs no episodes"
                );
                assert!(!run.status.success(), "{name}: run succeeded");
                assert!(run_err.contains("unreachable"), "{name}: {run_err}");
            } else {
                let expected = expectation(&path);
                assert!(
                    !run.status.success(),
                    "{name}: check refused it, run did not"
                );
                let at = format!("[{}]", expected.location);
                assert!(
                    run_err.contains(&at),
                    "{name}: run does not refuse it at `{at}`:\n{run_err}"
                );
            }
            assert!(
                !run_out.join("episodes.jsonl").exists(),
                "{name}: a refused run left a log"
            );
            checked += 1;
        }
    }
    assert!(checked >= 30, "only {checked} fixtures");
}

#[test]
fn a_valid_pipeline_prints_its_resolved_contract() {
    let dir = workspace_root().join("tests/fixtures/good_pipelines");
    let out = pvla(&dir, &["check", "remote_text_trace.toml"]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    for expected in [
        "remote_text_trace.toml: valid pipeline",
        "embedded, checkpoint",
        "for the camera's 320x240 images: hidden size 128, visual tokens 6x8, text coordinates in 128x96 pixels",
        "0. pick -> pick_text (text) -> point; consumes a point",
        "1. place -> place (pointing, lora pointing) -> point; consumes a point",
        "not reachable, not checked",
        "2. approach -> trace (vtg, lora vtg) -> trajectory (8 waypoints); consumes a trajectory",
        "template: \"{instruction}: point at the {color} {source}, written as {{x, y}}\"",
        "template (default): \"{instruction}. Place it on {goal}.\"",
        "task fields: color",
        "320 x 240 px",
        "K = [[311.794, 0, 159.75], [0, 311.794, 119.77], [0, 0, 1]]",
        "translation [0.0, -0.16, 0.36] m, rotation xyzw [0.0, 0.0, 1.0, 0.0]",
        "the median of a 3x3 window",
        "remote `pvla/executor/widowx`, timeout 2500 ms",
        "zenoh, listen [tcp/127.0.0.1:0], connect [tcp/127.0.0.1:7447]",
        "tasks stack_cube",
        "3 episodes per task, randomized layouts from seed 11, output runs/remote",
    ] {
        assert!(stdout.contains(expected), "no `{expected}` in\n{stdout}");
    }
}

/// `[run] suite` and `pvla run --suite` take the world's named task lists;
/// a name the world does not know is refused with the names it has.
#[test]
fn a_suite_names_the_worlds_tasks() {
    let root = workspace_root();
    let out = pvla(&root, &["check", "examples/bridge_widowx_instructed.toml"]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(stdout.contains("suite instructed"), "{stdout}");
    assert!(stdout.contains("96 episodes planned"), "{stdout}");

    let dir = tempfile::tempdir().unwrap();
    let pipeline = dir.path().join("unknown_suite.toml");
    std::fs::write(
        &pipeline,
        format!(
            "extends = \"{}\"\n\n[run]\nsuite = \"nope\"\n",
            root.join("examples/bridge_widowx.toml").display()
        ),
    )
    .unwrap();
    let out = pvla(dir.path(), &["check", "unknown_suite.toml"]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("world `widowx-sim` has no suite `nope` (it has canonical, instructed)")
            && stderr.contains("unknown_suite.toml:4:"),
        "{stderr}"
    );
    let out = pvla(
        dir.path(),
        &[
            "run",
            root.join("examples/bridge_widowx.toml").to_str().unwrap(),
            "--suite",
            "nope",
            "--out",
            "run",
        ],
    );
    let stderr = text(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("invalid argument --suite: world `widowx-sim` has no suite `nope`"),
        "{stderr}"
    );
    assert!(
        !dir.path().join("run").exists(),
        "a refused run leaves no directory"
    );
}

/// The built-in `libero` world starts LIBERO's sidecar itself; where its
/// venv is not installed, `pvla check` says so and how to build it.
#[test]
fn a_libero_world_without_its_venv_says_what_is_missing() {
    let root = workspace_root();
    let dir = tempfile::tempdir().unwrap();
    let pipeline = dir.path().join("libero.toml");
    std::fs::write(
        &pipeline,
        format!(
            "extends = \"{}\"\n\n[world]\nbuiltin = \"libero\"\nconfig = {{ suites = [\"libero_object\"] }}\n",
            root.join("examples/bridge_widowx.toml").display()
        ),
    )
    .unwrap();
    let venv = dir.path().join("no-venv-here");
    let out = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .args(["check", "libero.toml"])
        .current_dir(dir.path())
        .env("PVLA_LIBERO_VENV", &venv)
        .output()
        .unwrap();
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(
        stderr.contains(&format!("no LIBERO venv at {}", venv.display()))
            && stderr.contains("plugins/worlds/libero/setup.sh"),
        "{stderr}"
    );
    std::fs::write(
        &pipeline,
        format!(
            "extends = \"{}\"\n\n[world]\nbuiltin = \"libero\"\nconfig = {{ suite = \"libero_object\" }}\n",
            root.join("examples/bridge_widowx.toml").display()
        ),
    )
    .unwrap();
    let out = pvla(dir.path(), &["check", "libero.toml"]);
    let stderr = text(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("unknown key `suite`"),
        "{stderr}"
    );
}

/// Every example pipeline passes `pvla check`.
#[test]
fn every_example_passes_check() {
    let root = workspace_root();
    // Pipelines live in `examples/` and `examples/ablation/`; the other
    // folders hold training configs (`examples/train/`) and plugin crates.
    let mut examples = Vec::new();
    for dir in ["examples", "examples/ablation"] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.is_file() && path.extension().is_some_and(|e| e == "toml") {
                examples.push(path.strip_prefix(&root).unwrap().to_path_buf());
            }
        }
    }
    examples.sort();
    for required in [
        "examples/bridge_widowx.toml",
        "examples/bridge_widowx_curobo.toml",
        "examples/ablation/attention_attention.toml",
        "examples/ablation/attention_pointing.toml",
        "examples/ablation/ofg_attention.toml",
        "examples/ablation/ofg_pointing.toml",
        "examples/ablation/text_text.toml",
    ] {
        assert!(
            examples.contains(&PathBuf::from(required)),
            "{required} is missing"
        );
    }
    for example in &examples {
        let out = pvla(&root, &["check", example.to_str().unwrap()]);
        // The Embodied-R1 and NORA-1.5 pipelines need a checkpoint this
        // machine cannot download; `pvla run` would stop at it, so `pvla
        // check` says so, with where to get it.
        let stderr = text(&out.stderr);
        if stderr.contains("checkpoint directory checkpoints/Embodied-R1-3B") {
            assert!(
                example.to_string_lossy().contains("embodied_r1"),
                "{}",
                example.display()
            );
            continue;
        }
        // The LIBERO pipelines need the venv plugins/worlds/libero/setup.sh
        // builds (2.2 GB, not in CI); without it `pvla check` says so.
        if stderr.contains("world `libero` cannot start: no LIBERO venv") {
            assert!(
                example.to_string_lossy().contains("libero_"),
                "{}",
                example.display()
            );
            continue;
        }
        if stderr.contains("checkpoint directory checkpoints/nora-1.5") {
            assert!(
                example.ends_with("examples/nora15_ofg.toml"),
                "{}",
                example.display()
            );
            continue;
        }
        assert!(
            out.status.success() && text(&out.stdout).contains("valid pipeline"),
            "{} fails `pvla check`:\n{}",
            example.display(),
            text(&out.stderr)
        );
    }
}

/// An ablation differs from the base in its heads only, so its results
/// measure the interface and nothing else.
#[test]
fn ablations_change_only_the_heads() {
    let dir = workspace_root().join("examples/ablation");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let table: toml::Table = toml::from_str(&text).unwrap();
        let keys: Vec<&str> = table.keys().map(String::as_str).collect();
        assert_eq!(keys, ["extends", "heads"], "{}", path.display());
        assert_eq!(table["extends"].as_str(), Some("../bridge_widowx.toml"));
    }
}

#[test]
fn help_and_version() {
    let root = workspace_root();
    let help = pvla(&root, &["--help"]);
    assert!(help.status.success());
    assert!(text(&help.stdout).contains("check"));
    let check_help = pvla(&root, &["check", "--help"]);
    assert!(text(&check_help.stdout).contains("<PIPELINE>"));
    let version = pvla(&root, &["--version"]);
    assert!(version.status.success());
    assert_eq!(
        text(&version.stdout).trim(),
        format!("pvla {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn a_missing_file_is_an_error_naming_it() {
    let root = workspace_root();
    let out = pvla(&root, &["check", "no/such/pipeline.toml"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("cannot read pipeline file `no/such/pipeline.toml`"));
}

/// A reader that stops early (`pvla check x.toml | head -1`) ends the
/// command quietly: no panic, no backtrace.
#[test]
fn a_closed_pipe_ends_quietly() {
    use std::io::Read;
    let root = workspace_root();
    let mut child = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .args(["check", "examples/bridge_widowx.toml"])
        .current_dir(&root)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Close our end of stdout before the child writes its description.
    drop(child.stdout.take());
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    child.wait().unwrap();
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
}

/// An error on a line of megabytes shows the place and a capped excerpt.
#[test]
fn an_error_on_a_huge_line_is_capped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.toml");
    let base = workspace_root().join("tests/fixtures/bad_pipelines/bases/base.toml");
    let key = "x".repeat(10 << 20);
    std::fs::write(
        &path,
        format!("extends = {:?}\n[{key}]\n", base.to_str().unwrap()),
    )
    .unwrap();
    let out = pvla(dir.path(), &["check", "huge.toml"]);
    let stderr = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        &stderr[..stderr.len().min(2000)]
    );
    assert!(stderr.len() < 4096, "{} bytes of error", stderr.len());
    assert!(stderr.contains("huge.toml:2:"), "{stderr}");
}

/// The shipped model records the templates its heads were trained with:
/// the default templates pass quietly; a held-out phrasing is a warning
/// (not an error) that names the nearest trained template.
#[test]
fn a_template_the_heads_were_not_trained_with_is_a_warning_naming_the_nearest() {
    let root = workspace_root();
    let out = pvla(&root, &["check", "examples/bridge_widowx.toml"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        !text(&out.stdout).contains("warning:"),
        "{}",
        text(&out.stdout)
    );

    let out = pvla(
        &root,
        &["check", "examples/phrasings/slot_phrase_alone.toml"],
    );
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        stdout.matches("warning: not a phrasing").count(),
        2,
        "{stdout}"
    );
    assert!(
        stdout.contains("the nearest is \"{instruction}. Pick up {source}.\""),
        "{stdout}"
    );
    assert!(
        stdout.contains("the nearest is \"{instruction}. Place it on {goal}.\""),
        "{stdout}"
    );
    assert!(
        text(&out.stderr).contains("slot `pick`: the template \"Pick up {source}.\""),
        "{}",
        text(&out.stderr)
    );
}
