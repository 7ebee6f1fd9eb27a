//! The Python interop peers: PyPI `openpi-client` 0.1.2 (with numpy < 2,
//! `typing_extensions` and `websockets`), found in `$PVLA_OPENPI_PYTHON`,
//! else the virtual environment `.ci/run` makes
//! (`~/.cache/pvla-openpi-venv`), else `python3`. Without them a test says
//! so loudly and returns; under CI (`CI` set) it fails instead.

#![allow(dead_code)] // each test binary uses its own part of the support

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use pvla_test_support::Announced;

pub mod scripted;

pub fn peers_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers")
}

/// The Python interpreter with the peers' packages, or `None` after saying
/// why the test is skipped (a panic under CI).
pub fn python(test: &str) -> Option<PathBuf> {
    let mut candidates = Vec::new();
    if let Ok(p) = std::env::var("PVLA_OPENPI_PYTHON") {
        candidates.push(PathBuf::from(p));
    }
    if let Ok(home) = std::env::var("HOME") {
        candidates.push(Path::new(&home).join(".cache/pvla-openpi-venv/bin/python"));
    }
    candidates.push(PathBuf::from("python3"));
    let probe = "import numpy, websockets, typing_extensions; from openpi_client import msgpack_numpy, websocket_client_policy; assert numpy.__version__ < '2', numpy.__version__";
    for c in &candidates {
        let ok = Command::new(c)
            .args(["-c", probe])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return Some(c.clone());
        }
    }
    let message = format!(
        "SKIPPED {test}: no Python with openpi-client 0.1.2, numpy<2, typing_extensions and websockets (tried {candidates:?}); install them as .ci/run does"
    );
    if std::env::var_os("CI").is_some() {
        panic!("{message} (CI is set, so this is a failure)");
    }
    eprintln!("\n!!!!!!!! {message} !!!!!!!!\n");
    None
}

/// A Python peer process, killed on drop.
pub struct Peer {
    /// `None` once killed.
    process: Option<Announced>,
}

impl Peer {
    /// Start `script` of the peers directory; returns it and the port from
    /// its `listening <port>` line.
    pub fn start(python: &Path, script: &str) -> (Peer, u16) {
        let mut command = Command::new(python);
        command
            .arg(peers_dir().join(script))
            .current_dir(peers_dir())
            .stderr(Stdio::inherit());
        let process = Announced::start(command, "listening ");
        let port = process
            .line()
            .strip_prefix("listening ")
            .and_then(|p| p.trim().parse().ok())
            .unwrap_or_else(|| panic!("{script} printed {:?}", process.line()));
        (
            Peer {
                process: Some(process),
            },
            port,
        )
    }

    /// SIGKILL, as a crashed server.
    pub fn kill(&mut self) {
        if let Some(process) = self.process.take() {
            process.kill();
        }
    }
}
