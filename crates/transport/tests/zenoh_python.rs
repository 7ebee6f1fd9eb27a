//! Interop with a real Python Zenoh peer (PyPI `eclipse-zenoh` + `msgpack`):
//! it decodes every message kind the Rust side publishes, and its queryable
//! answers a Rust request. Mandatory under CI=true; skipped loudly otherwise
//! when python3 or the packages are missing.
#![cfg(feature = "zenoh")]

mod common;
#[path = "common/summary.rs"]
mod summary;

use std::io::{BufRead, BufReader, Lines};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use pvla_transport::zenoh::ZenohTransport;
use pvla_transport::{Message, Transport, ZenohConfig};

const WAIT: Duration = Duration::from_secs(20);

fn script() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/zenoh_peer.py")
}

fn python_ready() -> bool {
    common::require(
        "python3 with eclipse-zenoh and msgpack",
        common::python_has("zenoh, msgpack"),
    )
}

struct Peer {
    child: Child,
    lines: Lines<BufReader<ChildStdout>>,
}

impl Peer {
    fn start(args: &[&str]) -> Peer {
        let mut child = Command::new("python3")
            .arg(script())
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        assert_eq!(lines.next().unwrap().unwrap(), "READY");
        Peer { child, lines }
    }

    fn line(&mut self) -> String {
        self.lines
            .next()
            .expect("the python peer ended early")
            .unwrap()
    }

    fn finish(mut self) {
        let status = self.child.wait().unwrap();
        assert!(status.success(), "python peer exited with {status}");
    }
}

fn listener(port: u16) -> ZenohConfig {
    ZenohConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohConfig::default()
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_subscriber_decodes_every_message_kind() {
    if !python_ready() {
        return;
    }
    let port = free_port();
    let rust = ZenohTransport::open(&listener(port)).await.unwrap();
    let mut messages = common::samples();
    messages.push(common::observation(640, 480).into());
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let count = messages.len().to_string();
    let mut peer = tokio::task::spawn_blocking(move || {
        Peer::start(&["subscribe", &endpoint, "pvla/interop/**", &count])
    })
    .await
    .unwrap();
    rust.wait_for_subscribers("pvla/interop/messages", WAIT)
        .await
        .unwrap();
    for message in &messages {
        rust.publish("pvla/interop/messages", message)
            .await
            .unwrap();
    }
    let (peer, lines) = tokio::task::spawn_blocking(move || {
        let lines: Vec<String> = (0..messages.len()).map(|_| peer.line()).collect();
        (peer, (lines, messages))
    })
    .await
    .unwrap();
    let (lines, messages) = lines;
    for (line, message) in lines.iter().zip(&messages) {
        let got: serde_json::Value = serde_json::from_str(line).unwrap();
        summary::assert_same(&got, &summary::summary(message), message.kind().as_str());
    }
    peer.finish();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_queryable_answers_a_rust_request() {
    if !python_ready() {
        return;
    }
    let port = free_port();
    let rust = ZenohTransport::open(&listener(port)).await.unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let peer = tokio::task::spawn_blocking(move || {
        Peer::start(&["queryable", &endpoint, "pvla/interop/execute"])
    })
    .await
    .unwrap();
    rust.wait_for_service("pvla/interop/execute", WAIT)
        .await
        .unwrap();
    let request = common::execute_request();
    let reply = rust
        .request("pvla/interop/execute", &request.clone().into(), WAIT)
        .await
        .unwrap();
    let Message::ExecuteResult(result) = reply else {
        panic!("expected an execute_result, got {reply:?}");
    };
    assert_eq!(result.header.frame_id, "python");
    assert_ne!(result.header.correlation_id, 0);
    assert!(result.step.done);
    let [pvla_interface::Command::JointTrajectory(t)] = &result.step.commands[..] else {
        panic!(
            "expected one joint trajectory, got {:?}",
            result.step.commands
        );
    };
    assert_eq!(t.joint_names, request.request.robot.joint_names);
    assert_eq!(t.positions, vec![request.request.robot.positions.clone()]);
    let failure = result.step.failure.unwrap();
    assert_eq!(failure.stage, pvla_interface::FailureStage::Place);
    assert_eq!(failure.reason, "slots: pick,place");
    assert_eq!(result.step.timings.execution_s, 1.5);
    tokio::task::spawn_blocking(move || {
        let mut peer = peer;
        assert_eq!(peer.line(), "REPLIED");
        peer.finish();
    })
    .await
    .unwrap();
}
