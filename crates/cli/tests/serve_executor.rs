//! `pvla serve-executor` as a separate process, reached by a
//! `RemoteExecutor` over Zenoh on loopback (multicast scouting off): a
//! request succeeds, an executor error comes back as an error, a server
//! SIGKILLed mid-request gives the caller `Unreachable` (recorded as a
//! failed episode, stage `other`), and after a restart the next request
//! succeeds with the same client.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;
use pvla_test_support::free_endpoint;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use pvla_conformance::valid_request;
use pvla_contracts::FailureStage;
use pvla_execution::{ExecutionError, Executor};
use pvla_remote::{BlockingTransport, RemoteExecutor, TransportConfig, unreachable_outcome};
use pvla_transport::ZenohConfig;

const WORKSPACE_CONFIG: &str = r#"{"center": [0.3, 0.0, 0.1], "radius": 0.5}"#;

/// A running `pvla serve-executor`, killed (SIGKILL) when dropped.
struct Server {
    child: Child,
    stderr: BufReader<std::process::ChildStderr>,
}

impl Server {
    /// Starts serving `plugin` on `key`, connecting to `connect` (and
    /// listening on `listen`), and waits for its `serving` line.
    fn start(plugin: &Path, key: &str, connect: &str, listen: Option<&str>) -> Server {
        let mut command = Command::new(env!("CARGO_BIN_EXE_pvla"));
        command.args([
            "serve-executor",
            "--executor",
            plugin.to_str().unwrap(),
            "--config",
            WORKSPACE_CONFIG,
            "--transport",
            "zenoh",
            "--key",
            key,
            "--connect",
            connect,
        ]);
        if let Some(listen) = listen {
            command.args(["--listen", listen]);
        }
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start pvla serve-executor");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let stderr = BufReader::new(child.stderr.take().unwrap());
        assert!(line.starts_with("serving "), "first line: {line:?}");
        assert!(line.contains(key), "{line}");
        Server { child, stderr }
    }

    /// Blocks until the server logs a line containing `what`.
    fn wait_for_log(&mut self, what: &str) {
        let mut line = String::new();
        loop {
            line.clear();
            let n = self.stderr.read_line(&mut line).unwrap();
            assert!(n > 0, "the server exited before logging {what:?}");
            if line.contains(what) {
                return;
            }
        }
    }

    fn kill(mut self) {
        // Child::kill sends SIGKILL on Unix.
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits until the freshly (re)started server's services are routed to
/// `remote` and returns the name it describes itself with. Only a server
/// that never becomes reachable fails here.
fn wait_reachable(remote: &RemoteExecutor) -> String {
    for _ in 0..400 {
        match remote.fetch_description() {
            Ok(description) => return description.name,
            Err(ExecutionError::Unreachable { .. }) => {
                std::thread::sleep(Duration::from_millis(25))
            }
            Err(other) => panic!("unexpected error while waiting for the server: {other}"),
        }
    }
    panic!("the server on {} never became reachable", remote.key());
}

fn client(listen: &str) -> Arc<BlockingTransport> {
    let settings = TransportConfig {
        zenoh: ZenohConfig {
            listen: vec![listen.to_string()],
            ..ZenohConfig::default()
        },
        ..TransportConfig::default()
    };
    assert!(!settings.zenoh.multicast_scouting);
    Arc::new(BlockingTransport::open(&settings).unwrap())
}

#[test]
fn a_killed_server_is_unreachable_and_a_restarted_one_serves_the_next_request() {
    let reachability = support::compile_c_plugin("examples/c-plugin/reachability.c");
    let hangs = support::compile_c_plugin("crates/test-support/plugins/hangs_in_execute.c");
    let key = format!("pvla/executor/reach{}", std::process::id());
    let client_endpoint = free_endpoint();
    let transport = client(&client_endpoint);

    // 1. A request that succeeds, and an executor error that comes back as one.
    let server = Server::start(&reachability, &key, &client_endpoint, None);
    let mut remote = loop {
        match RemoteExecutor::connect(transport.clone(), &key, Duration::from_secs(3)) {
            Ok(remote) => break remote,
            Err(ExecutionError::Unreachable { .. }) => {
                std::thread::sleep(Duration::from_millis(25))
            }
            Err(other) => panic!("connect: {other}"),
        }
    };
    assert_eq!(remote.describe().name, "reachability-c");
    let request = valid_request(&remote.describe().slots).unwrap();
    let step = remote.execute(&request).unwrap();
    assert!(step.done && step.failure.is_none(), "{step:?}");
    let mut missing_place = request.clone();
    missing_place.targets.retain(|t| t.slot != "place");
    let err = remote.execute(&missing_place).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Remote { message, .. } if message.contains("place")),
        "{err}"
    );
    // The server survived its executor's error.
    assert!(remote.execute(&request).unwrap().failure.is_none());
    server.kill();

    // 2. A server whose executor never returns, SIGKILLed mid-request.
    let mut server = Server::start(&hangs, &key, &client_endpoint, None);
    assert_eq!(wait_reachable(&remote), "hangs");
    let caller = std::thread::spawn({
        let request = request.clone();
        move || {
            let result = remote.execute(&request);
            (remote, result)
        }
    });
    server.wait_for_log("execute");
    server.kill();
    let (mut remote, result) = caller.join().unwrap();
    let err = result.unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Unreachable { key: k, .. } if k == &format!("{key}/execute")),
        "{err}"
    );
    let recorded = unreachable_outcome(&err).expect("unreachable maps to an outcome");
    assert!(!recorded.success);
    let failure = recorded.failure.unwrap();
    assert_eq!(failure.stage, FailureStage::Other);
    assert!(
        failure.reason.starts_with("executor unreachable"),
        "{}",
        failure.reason
    );

    // 3. Restarted: the same client's next execute succeeds.
    let listen = free_endpoint();
    let _server = Server::start(&reachability, &key, &client_endpoint, Some(&listen));
    assert_eq!(wait_reachable(&remote), "reachability-c");
    let step = remote.execute(&request).unwrap();
    assert!(step.done && step.failure.is_none(), "{step:?}");

    // `pvla plugins --pipeline` describes the remote executor of a pipeline.
    let dir = tempfile::tempdir().unwrap();
    let example = support::workspace_root().join("examples/bridge_widowx.toml");
    let pipeline = dir.path().join("remote.toml");
    std::fs::write(
        &pipeline,
        format!(
            "extends = {:?}\n[executor]\nremote = \"{key}\"\ntimeout_ms = 3000\n[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"{listen}\"]\n",
            example.to_str().unwrap()
        ),
    )
    .unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_pvla"))
        .args(["plugins", "--pipeline", pipeline.to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{text}");
    assert!(
        text.contains(&format!(
            "remote {key} over zenoh (timeout 3000 ms): reachability-c 0.1.0; slots pick:point, place:point"
        )),
        "{text}"
    );
}

#[test]
fn a_bad_key_or_config_is_refused_by_name() {
    for (key, expected) in [
        ("pvla/executor/a/b", "pvla/executor/a/b"),
        ("pvla/executor/x", "unknown executor `nonexistent-builtin`"),
    ] {
        let output = Command::new(env!("CARGO_BIN_EXE_pvla"))
            .args([
                "serve-executor",
                "--executor",
                "nonexistent-builtin",
                "--key",
                key,
            ])
            .output()
            .unwrap();
        assert_eq!(output.status.code(), Some(1), "{key}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(expected), "{key}: {stderr}");
    }
}
