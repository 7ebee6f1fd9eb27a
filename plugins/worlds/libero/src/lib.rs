//! The LIBERO world, Rust side: finds the venv `setup.sh` built, starts the
//! Python sidecar (`sidecar.py`, next to this crate's manifest) and stops it.
//!
//! The sidecar serves LIBERO's tasks as a world (`pvla/world/<name>`) over
//! Zenoh; `RemoteWorld` reaches it like any served world (see `README.md`).
//! [`builtin`] registers the built-in world `libero`, which starts the
//! sidecar itself and reaches it that way; [`dataset`] generates training
//! data from LIBERO's scenes (`pvla dataset generate --world libero`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use pvla_remote::{SidecarNotReady, SidecarProcess};

use thiserror::Error;

pub mod builtin;
pub mod dataset;

/// The environment variable naming the venv (default
/// `$HOME/.cache/pvla-libero/venv`), as `setup.sh` reads it.
pub const VENV_VAR: &str = "PVLA_LIBERO_VENV";

#[derive(Debug, Error)]
pub enum LiberoError {
    #[error(
        "no LIBERO venv at {venv} (no {python}): build it with plugins/worlds/libero/setup.sh (or point {VENV_VAR} at one)"
    )]
    NoVenv { venv: PathBuf, python: PathBuf },
    #[error("cannot start `{python} {script}`: {message}")]
    Spawn {
        python: PathBuf,
        script: PathBuf,
        message: String,
    },
    #[error("the sidecar did not come up: {0}")]
    NotReady(pvla_remote::SidecarNotReady),
    /// The data set generator failed, or what it wrote does not read back.
    #[error("libero dataset: {0}")]
    Dataset(String),
}

/// The sidecar script.
pub fn sidecar_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sidecar.py")
}

/// The venv: `$PVLA_LIBERO_VENV`, else `$HOME/.cache/pvla-libero/venv`.
pub fn venv_dir() -> PathBuf {
    match std::env::var_os(VENV_VAR) {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => {
            let home = std::env::var_os("HOME").unwrap_or_default();
            Path::new(&home).join(".cache/pvla-libero/venv")
        }
    }
}

/// The venv's interpreter, or why there is none.
pub fn venv_python() -> Result<PathBuf, LiberoError> {
    let venv = venv_dir();
    let python = venv.join("bin/python");
    if python.is_file() {
        Ok(python)
    } else {
        Err(LiberoError::NoVenv { venv, python })
    }
}

/// How to start a sidecar.
#[derive(Debug, Clone)]
pub struct SidecarOptions {
    /// The interpreter: the venv's ([`venv_python`]).
    pub python: PathBuf,
    /// Zenoh endpoint to listen on, e.g. `tcp/127.0.0.1:7470`.
    pub listen: String,
    /// `pvla/world/<name>`.
    pub key: String,
    /// Suites to serve (empty: the sidecar's default, all five).
    pub suites: Vec<String>,
    /// Square image side, pixels.
    pub size: u32,
    /// How long warm-up (catalogue, first env, one reset) may take.
    pub ready_timeout: Duration,
    /// How a reset lets the scene come to rest.
    pub settle: Settle,
}

/// How the sidecar's reset lets the scene come to rest before the first
/// observation (world.py's `Settle`): `steps` control steps with the arm
/// still (openpi's protocol: 10), then, with `until_still_m_s`, on until
/// every object's free joint moves slower than that, at most `max_steps`
/// in all; the steps past `steps` are charged to the episode's budget.
#[derive(Debug, Clone, PartialEq)]
pub struct Settle {
    pub steps: u32,
    pub until_still_m_s: Option<f64>,
    pub max_steps: u32,
}

impl Default for Settle {
    /// openpi's protocol: 10 steps, no more.
    fn default() -> Self {
        Settle {
            steps: 10,
            until_still_m_s: None,
            max_steps: 60,
        }
    }
}

impl Settle {
    /// The sidecar's (and oracle.py's) command-line options for it.
    pub fn args(&self) -> Vec<String> {
        let mut args = vec![
            "--settle-steps".to_string(),
            self.steps.to_string(),
            "--settle-max-steps".to_string(),
            self.max_steps.to_string(),
        ];
        if let Some(speed) = self.until_still_m_s {
            args.extend(["--settle-until-still".to_string(), speed.to_string()]);
        }
        args
    }
}

/// A running sidecar; killed when dropped.
pub struct Sidecar(SidecarProcess);

impl Sidecar {
    /// Starts the sidecar and waits for its `ready` line. Its stderr (one
    /// line per call) is the caller's.
    pub fn start(options: &SidecarOptions) -> Result<Sidecar, LiberoError> {
        let script = sidecar_script();
        let mut command = Command::new(&options.python);
        command
            .arg(&script)
            .args(["--listen", &options.listen, "--key", &options.key])
            .args(["--size", &options.size.to_string()]);
        if !options.suites.is_empty() {
            command.args(["--suites", &options.suites.join(",")]);
        }
        command.args(options.settle.args());
        SidecarProcess::start(command, options.ready_timeout)
            .map(Sidecar)
            .map_err(|e| match e {
                SidecarNotReady::Spawn(message) => LiberoError::Spawn {
                    python: options.python.clone(),
                    script,
                    message,
                },
                silent => LiberoError::NotReady(silent),
            })
    }

    /// The `ready ...` line it printed.
    pub fn ready_line(&self) -> &str {
        self.0.ready_line()
    }
}
