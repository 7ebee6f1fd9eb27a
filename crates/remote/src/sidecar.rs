//! [`SidecarProcess`]: a sidecar is a process of its own (a Python program
//! wrapping cuRobo, LIBERO or a policy) that serves a remote component over
//! the transport and prints one `ready ...` line on stdout once it does.
//! Starting one, waiting for that line without hanging on a silent one, and
//! killing it (on drop too) is the same for every sidecar; what it is asked
//! to serve is the caller's command line.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A running sidecar, killed when dropped.
#[derive(Debug)]
pub struct SidecarProcess {
    child: Child,
    ready_line: String,
}

/// Why a sidecar did not come up: it could not be spawned, or it did not
/// print `ready ...` in time (or exited first). Callers turn it into their
/// own error, naming the script and what to install.
#[derive(Debug, Clone, PartialEq)]
pub enum SidecarNotReady {
    /// The process could not be started (no interpreter, no script).
    Spawn(String),
    /// No `ready` line within `timeout`; the lines it printed before, and
    /// how it ended when it did.
    Silent {
        timeout: Duration,
        said: Vec<String>,
        ended: Option<String>,
    },
}

impl std::fmt::Display for SidecarNotReady {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SidecarNotReady::Spawn(message) => write!(f, "{message}"),
            SidecarNotReady::Silent {
                timeout,
                said,
                ended,
            } => {
                write!(f, "no `ready` line within {timeout:?}")?;
                if let Some(status) = ended {
                    write!(f, " (it ended: {status})")?;
                }
                write!(f, "; its stdout: {said:?}")
            }
        }
    }
}

impl SidecarProcess {
    /// Spawns `command` with its stdout piped (its stderr is the caller's,
    /// so a sidecar's complaints show) and waits at most `ready_timeout`
    /// for a line starting with `ready `. Lines are read on a thread, so a
    /// silent sidecar cannot hang the wait; one that is not ready in time is
    /// killed.
    pub fn start(
        mut command: Command,
        ready_timeout: Duration,
    ) -> Result<SidecarProcess, SidecarNotReady> {
        let mut child = command
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| SidecarNotReady::Spawn(e.to_string()))?;
        let Some(stdout) = child.stdout.take() else {
            let _ = child.kill();
            return Err(SidecarNotReady::Spawn("no stdout pipe".into()));
        };
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let deadline = Instant::now() + ready_timeout;
        let mut said = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(line) if line.starts_with("ready ") => {
                    return Ok(SidecarProcess {
                        child,
                        ready_line: line,
                    });
                }
                Ok(line) => said.push(line),
                // Timed out, or stdout closed (the sidecar exited).
                Err(_) => {
                    let _ = child.kill();
                    let ended = child.wait().ok().map(|s| s.to_string());
                    return Err(SidecarNotReady::Silent {
                        timeout: ready_timeout,
                        said,
                        ended,
                    });
                }
            }
        }
    }

    /// The `ready ...` line it printed.
    pub fn ready_line(&self) -> &str {
        &self.ready_line
    }

    /// Kills the sidecar now (what a crash looks like to its clients).
    pub fn kill(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for SidecarProcess {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shell(script: &str) -> Command {
        let mut c = Command::new("sh");
        c.args(["-c", script]);
        c
    }

    #[test]
    fn a_sidecar_is_ready_at_its_ready_line() {
        let up = SidecarProcess::start(
            shell("echo warming up; echo 'ready pvla/x'; sleep 30"),
            Duration::from_secs(10),
        )
        .unwrap();
        assert_eq!(up.ready_line(), "ready pvla/x");
        up.kill();
    }

    #[test]
    fn a_sidecar_that_exits_or_stays_silent_is_not_ready() {
        match SidecarProcess::start(shell("echo oops; exit 3"), Duration::from_secs(10)) {
            Err(SidecarNotReady::Silent { said, ended, .. }) => {
                assert_eq!(said, ["oops"]);
                assert!(ended.is_some_and(|s| s.contains('3')));
            }
            other => panic!("{other:?}"),
        }
        let silent = SidecarProcess::start(shell("sleep 30"), Duration::from_millis(200));
        assert!(
            matches!(silent, Err(SidecarNotReady::Silent { ref said, .. }) if said.is_empty()),
            "{silent:?}"
        );
        let missing =
            SidecarProcess::start(Command::new("/nonexistent/python3"), Duration::from_secs(1));
        assert!(
            matches!(missing, Err(SidecarNotReady::Spawn(_))),
            "{missing:?}"
        );
    }
}
