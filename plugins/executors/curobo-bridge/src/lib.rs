//! The cuRobo bridge, Rust side: starts the Python sidecar
//! (`sidecar.py`, next to this crate's manifest) and stops it.
//!
//! The sidecar serves the planner protocol of `pvla-motion-planner`
//! (`planner` and `remote` modules) over Zenoh, with cuRobo v0.8 when it is
//! importable and the numpy planner double otherwise; see `README.md`. The
//! `curobo-planner` executor reaches it; this crate only manages the
//! process, for tests and for `check.sh`-style scripts.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use pvla_remote::{SidecarNotReady, SidecarProcess};
use thiserror::Error;

/// The packages the sidecar imports, pinned as `.ci/run` installs them.
pub const PIP_INSTALL: &str =
    "python3 -m pip install eclipse-zenoh==1.10.2 msgpack==1.2.4 numpy==2.4.6 PyYAML==6.0.3";

#[derive(Debug, Error)]
pub enum BridgeError {
    #[error("cannot start `python3 {script}`: {message}")]
    Spawn { script: PathBuf, message: String },
    #[error("the sidecar did not report ready within {timeout:?}: {said}")]
    NotReady { timeout: Duration, said: String },
}

/// The sidecar script.
pub fn sidecar_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sidecar.py")
}

/// Whether `python3` can import the sidecar's packages (`zenoh, msgpack,
/// numpy, yaml`).
pub fn python_ready() -> bool {
    Command::new("python3")
        .args(["-c", "import zenoh, msgpack, numpy, yaml"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A running sidecar; killed when dropped.
pub struct Sidecar(SidecarProcess);

/// How to start a sidecar.
#[derive(Debug, Clone)]
pub struct SidecarOptions {
    /// The cuRobo robot configuration (`pvla robot export`).
    pub robot: PathBuf,
    /// Zenoh endpoint to listen on, e.g. `tcp/127.0.0.1:7460`.
    pub listen: String,
    pub key: String,
    /// `auto`, `curobo` or `double`.
    pub backend: String,
    /// The Python interpreter (`python3`, or a venv's).
    pub python: PathBuf,
    /// How long warm-up may take before `ready`.
    pub ready_timeout: Duration,
}

impl Sidecar {
    /// Starts the sidecar and waits for its `ready` line (stderr is the
    /// test's, so its complaints show).
    pub fn start(options: &SidecarOptions) -> Result<Sidecar, BridgeError> {
        let script = sidecar_script();
        let mut command = Command::new(&options.python);
        command
            .arg(&script)
            .arg("--robot")
            .arg(&options.robot)
            .args(["--listen", &options.listen, "--key", &options.key])
            .args(["--backend", &options.backend]);
        SidecarProcess::start(command, options.ready_timeout)
            .map(Sidecar)
            .map_err(|e| match e {
                SidecarNotReady::Spawn(message) => BridgeError::Spawn { script, message },
                silent => BridgeError::NotReady {
                    timeout: options.ready_timeout,
                    said: silent.to_string(),
                },
            })
    }

    /// The `ready ...` line it printed.
    pub fn ready_line(&self) -> &str {
        self.0.ready_line()
    }

    /// Kills the sidecar now (what a crash looks like to the executor).
    pub fn kill(self) {
        self.0.kill();
    }
}
