//! What the workspace's integration tests and benches share (a dev
//! dependency only, never linked into a shipped binary): plugins built for
//! real (C files with the system C compiler, Rust plugin crates with the
//! cargo running the tests), free loopback ports, and child processes that
//! announce themselves with a first line (`pvla serve-*`, Python sidecars
//! and peers) and are killed on drop. Paths are taken from the workspace
//! root, so a test of any crate can name any file.
//!
//! Panicking is this crate's error handling: every function is called from
//! a test or a bench, where a panic is a failed test with its message.
#![allow(clippy::unwrap_used)]

mod process;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use pvla_transport::{Backend, TransportConfig, ZenohConfig};

pub use process::Announced;

/// The workspace root: the nearest directory at or above this crate that
/// holds `crates/execution`.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .find(|dir| dir.join("crates/execution/include").is_dir())
        .expect("the crate lives inside the pointing-vla workspace")
        .to_path_buf()
}

/// `crates/execution/include`, where `pvla_executor.h` and `pvla_world.h` live.
pub fn include_dir() -> PathBuf {
    workspace_root().join("crates/execution/include")
}

/// A scratch directory for build outputs: the target directory's `tmp`
/// (cargo's `CARGO_TARGET_TMPDIR`), found from the running test or bench
/// binary (`<target>/<profile>/deps/<binary>`), so outputs persist between
/// runs as cargo's own do.
pub fn scratch_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe
        .ancestors()
        .nth(3)
        .unwrap_or_else(|| panic!("{} is not under <target>/<profile>/deps", exe.display()));
    let dir = target.join("tmp");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A loopback TCP port nobody listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// [`free_port`] as a Zenoh endpoint, `tcp/127.0.0.1:<port>`.
pub fn free_endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// A path for a new build output. Never reused: overwriting a shared
/// library that is loaded in this process would crash it.
fn fresh_output(stem: &str, extension: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    scratch_dir().join(format!("{stem}-{}-{n}.{extension}", std::process::id()))
}

fn run_cc(args: &[&std::ffi::OsStr]) {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let output = Command::new(&cc)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run the C compiler `{cc}`: {e}"));
    assert!(
        output.status.success(),
        "{cc} {args:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Compiles `source` (relative to the workspace root) into a shared library
/// with `cc -shared -fPIC`, warnings as errors, and returns its path.
pub fn compile_c_plugin(source: &str) -> PathBuf {
    let source = workspace_root().join(source);
    let stem = source.file_stem().unwrap().to_string_lossy().into_owned();
    let out = fresh_output(&stem, "so");
    let include = include_dir();
    run_cc(&[
        "-std=c11".as_ref(),
        "-Wall".as_ref(),
        "-Wextra".as_ref(),
        "-Werror".as_ref(),
        "-O2".as_ref(),
        "-shared".as_ref(),
        "-fPIC".as_ref(),
        "-I".as_ref(),
        include.as_os_str(),
        source.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "-lm".as_ref(),
    ]);
    out
}

/// Compiles and links an executable from `source`, returns its path.
pub fn compile_c_program(source: &Path) -> PathBuf {
    let stem = source.file_stem().unwrap().to_string_lossy().into_owned();
    let out = fresh_output(&stem, "bin");
    let include = include_dir();
    run_cc(&[
        "-std=c11".as_ref(),
        "-Wall".as_ref(),
        "-Wextra".as_ref(),
        "-Werror".as_ref(),
        "-I".as_ref(),
        include.as_os_str(),
        source.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    out
}

/// Builds the cdylib of workspace package `package` with the cargo that runs
/// these tests, in the same profile, and returns the library's path.
pub fn build_rust_plugin(package: &str) -> PathBuf {
    build_rust_plugin_with(package, &[])
}

/// As [`build_rust_plugin`], with the package's `features` turned on (for a
/// package whose C ABI exports are not a default feature).
pub fn build_rust_plugin_with(package: &str, features: &[&str]) -> PathBuf {
    // One cargo build at a time from this process; cargo's own lock would
    // serialise them anyway, this keeps the output readable.
    static BUILD: Mutex<()> = Mutex::new(());
    let _guard = BUILD.lock().unwrap_or_else(|e| e.into_inner());
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut command = Command::new(&cargo);
    // A target directory of its own: `-p` builds the package with its own
    // features, and the unhashed rlib of a cdylib package would overwrite the
    // workspace build's, which the workspace's doc tests then fail to link.
    let target_dir = scratch_dir().join("plugin-builds");
    command.current_dir(workspace_root()).args([
        "build",
        "-p",
        package,
        "--message-format=json-render-diagnostics",
    ]);
    command.arg("--target-dir").arg(&target_dir);
    if !features.is_empty() {
        command.arg("--features").arg(features.join(","));
    }
    if !cfg!(debug_assertions) {
        command.arg("--release");
    }
    let output = command
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{cargo}`: {e}"));
    assert!(
        output.status.success(),
        "cargo build -p {package} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    stdout
        .lines()
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
        .filter(|m| m["reason"] == "compiler-artifact")
        .filter(|m| {
            m["package_id"]
                .as_str()
                .is_some_and(|id| id.contains(&format!("#{package}@")))
        })
        .filter(|m| {
            m["target"]["kind"]
                .as_array()
                .is_some_and(|kinds| kinds.iter().any(|k| k == "cdylib"))
        })
        .flat_map(|m| {
            m["filenames"]
                .as_array()
                .cloned()
                .unwrap_or_default()
                .into_iter()
                .filter_map(|f| f.as_str().map(PathBuf::from))
        })
        .find(|f| f.extension().is_some_and(|e| e == "so"))
        .unwrap_or_else(|| panic!("cargo built no cdylib for {package}:\n{stdout}"))
}

/// Zenoh settings for a test peer on loopback: `listen` and `connect`
/// endpoints (`tcp/127.0.0.1:<port>`), multicast scouting off.
pub fn zenoh_loopback(listen: Vec<String>, connect: Vec<String>) -> TransportConfig {
    TransportConfig {
        kind: Backend::Zenoh,
        zenoh: ZenohConfig {
            listen,
            connect,
            multicast_scouting: false,
            ..ZenohConfig::default()
        },
        ..TransportConfig::default()
    }
}

/// Whether a test's external software is here (`available`). When it is
/// not, the test fails under `CI=true` (where `.ci/run` installs it all) and
/// is otherwise skipped, loudly: `what` names the missing software and how
/// to install it. The line goes straight to the process's stderr, since
/// `cargo test` shows a passing test's captured output to nobody.
pub fn require(what: &str, available: bool) -> bool {
    if available {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{what} is required under CI=true but missing (see .ci/run)");
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "\n*** SKIPPED: {what} is missing (this test is mandatory under CI=true) ***\n"
    );
    false
}

/// Whether `python3 -c "import <modules>"` succeeds.
pub fn python_has(modules: &str) -> bool {
    Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success())
}
