//! A server that takes a request and never answers, run as a child process
//! of the test binary (one of its ignored tests): the killed-mid-request
//! tests start it, wait until their request reached it, and kill it.

use std::io::{BufRead, BufReader, Lines};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use pvla_transport::BlockingTransport;

/// The key the hanging server serves.
pub const KEY: &str = "pvla/test/hang";

/// The child's body: serves [`KEY`], prints `READY`, and prints `REQUEST`
/// when a request arrives, which it never answers.
pub fn serve_forever(transport: &BlockingTransport) -> ! {
    let _service = transport
        .serve(
            KEY,
            Box::new(|_| {
                println!("REQUEST");
                loop {
                    std::thread::sleep(Duration::from_secs(60));
                }
            }),
        )
        .unwrap();
    println!("READY");
    loop {
        std::thread::sleep(Duration::from_secs(60));
    }
}

/// A running hanging server.
pub struct HangingServer {
    child: Child,
    lines: Lines<BufReader<ChildStdout>>,
}

impl HangingServer {
    /// Runs this test binary's ignored test `child_test` with `env` set and
    /// waits for its `READY`.
    pub fn start(child_test: &str, env: (&str, &str)) -> HangingServer {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                child_test,
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(env.0, env.1)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        assert!(lines.any(|l| l.unwrap().contains("READY")));
        HangingServer { child, lines }
    }

    /// Blocks until the server prints `REQUEST` (or exits), then kills it:
    /// whether the request reached it.
    pub fn kill_after_request(mut self) -> bool {
        let saw = self.lines.any(|l| l.unwrap().contains("REQUEST"));
        self.child.kill().unwrap();
        self.child.wait().unwrap();
        saw
    }
}
