//! [`Announced`]: a child process that says it is ready with its first line.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

/// A child process (a `pvla serve-*` server, a Python sidecar or peer) that
/// prints one line when it is ready to serve, killed on drop so a failed
/// test leaves no server behind.
pub struct Announced {
    child: Child,
    line: String,
}

impl Announced {
    /// Spawns `command` with its stdout piped and waits for its first line,
    /// which must start with `ready_prefix` (`serving `, `ready pvla/...`,
    /// `listening `). The command's stderr is left as the caller set it.
    pub fn start(mut command: Command, ready_prefix: &str) -> Announced {
        let mut child = command
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {command:?}: {e}"));
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let mut started = Announced { child, line };
        if !started.line.starts_with(ready_prefix) {
            let status = started.child.try_wait().ok().flatten();
            panic!(
                "{command:?} printed {:?} (exit {status:?}), not a line starting with {ready_prefix:?}",
                started.line
            );
        }
        started
    }

    /// The ready line, without its line break.
    pub fn line(&self) -> &str {
        self.line.trim_end()
    }

    /// The process's id, to signal it.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Kills the process now, as a crash would, and reaps it.
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Announced {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
