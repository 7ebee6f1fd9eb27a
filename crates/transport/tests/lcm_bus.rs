//! The LCM backend through liblcm: in process on `memq://`, and across
//! processes on `udpm://` inside a private network namespace the test makes
//! for itself (`unshare -rn`, multicast routed on its own loopback), where a
//! real Python LCM peer with `lcm-gen -p` classes decodes and re-encodes
//! every message kind, sends its own, and answers a request, and a killed server gives
//! a timeout. Nothing here touches the host's network.
#![allow(clippy::unwrap_used)]
#![cfg(feature = "lcm")]

mod common;
#[path = "common/hanging.rs"]
mod hanging;
#[path = "common/summary.rs"]
mod summary;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use pvla_transport::lcm::LcmTransport;
use pvla_transport::{
    Backend, BlockingTransport, ErrorKind, ErrorMsg, GraspHintRequest, Header, Heartbeat,
    LcmConfig, Message, Transport, TransportConfig, TransportError, lcm::codec,
};

const WAIT: Duration = Duration::from_secs(10);
const UDPM: &str = "udpm://239.255.76.67:7667?ttl=0";
const IN_NAMESPACE: &str = "PVLA_TEST_LCM_IN_NETNS";

fn memq() -> LcmTransport {
    LcmTransport::open(&LcmConfig {
        url: "memq://".into(),
    })
    .unwrap()
}

fn executor_handler() -> pvla_transport::RequestHandler {
    Box::new(|message| match message {
        Message::ExecuteRequest(r) => {
            let mut result = common::execute_result();
            result.step.done = r.request.targets.len() == 2;
            Ok(result.into())
        }
        // A typed refusal is a reply message like any other.
        Message::GraspHintRequest(r) => Ok(ErrorMsg {
            header: r.header,
            kind: ErrorKind::NotOffered,
            message: "no grasp hints here".into(),
        }
        .into()),
        other => Err(format!(
            "this service takes execute requests, not {}",
            other.kind()
        )),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memq_publish_subscribe_delivers_every_kind_in_order() {
    let lcm = memq();
    let mut subscription = lcm.subscribe("pvla/test/messages").await.unwrap();
    let mut messages = common::samples();
    messages.push(common::observation(640, 480).into());
    for m in &messages {
        lcm.publish("pvla/test/messages", m).await.unwrap();
    }
    for m in &messages {
        let got = subscription.recv_timeout(WAIT).await.unwrap();
        assert_eq!(got.key, "pvla/test/messages");
        assert_eq!(&got.message, m);
    }
    // A channel name is matched exactly, not as a regular expression.
    let mut exact = lcm.subscribe("pvla.test").await.unwrap();
    lcm.publish("pvlaXtest", &common::heartbeat().into())
        .await
        .unwrap();
    lcm.publish("pvla.test", &common::heartbeat().into())
        .await
        .unwrap();
    assert_eq!(exact.recv_timeout(WAIT).await.unwrap().key, "pvla.test");
    assert!(
        exact
            .recv_timeout(Duration::from_millis(100))
            .await
            .is_err()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memq_late_subscriber_gets_what_follows() {
    let lcm = memq();
    let beat = |sequence| -> Message {
        Heartbeat {
            header: Header::now("t"),
            node: "n".into(),
            sequence,
        }
        .into()
    };
    lcm.publish("pvla/test/late", &beat(0)).await.unwrap();
    let mut subscription = lcm.subscribe("pvla/test/late").await.unwrap();
    lcm.publish("pvla/test/late", &beat(1)).await.unwrap();
    match subscription.recv_timeout(WAIT).await.unwrap().message {
        Message::Heartbeat(h) => assert_eq!(h.sequence, 1),
        other => panic!("{other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memq_request_reply_remote_error_and_timeout() {
    let lcm = memq();
    let service = lcm
        .serve("pvla/test/execute", executor_handler())
        .await
        .unwrap();
    let reply = lcm
        .request("pvla/test/execute", &common::execute_request().into(), WAIT)
        .await
        .unwrap();
    match reply {
        Message::ExecuteResult(r) => {
            assert!(r.step.done);
            assert_ne!(r.header.correlation_id, 0);
        }
        other => panic!("{other:?}"),
    }
    let hint = GraspHintRequest {
        header: Header::now("base_link"),
        pick: [0.3, 0.0, 0.0],
    };
    match lcm
        .request("pvla/test/execute", &hint.into(), WAIT)
        .await
        .unwrap()
    {
        Message::Error(e) => {
            assert_eq!(e.kind, ErrorKind::NotOffered);
            assert_ne!(e.header.correlation_id, 0);
        }
        other => panic!("{other:?}"),
    }
    let err = lcm
        .request("pvla/test/execute", &common::heartbeat().into(), WAIT)
        .await
        .unwrap_err();
    assert!(
        matches!(&err, TransportError::Remote { message, .. } if message.contains("not heartbeat")),
        "{err}"
    );
    drop(service);
    let err = lcm
        .request(
            "pvla/test/execute",
            &common::execute_request().into(),
            Duration::from_millis(300),
        )
        .await
        .unwrap_err();
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memq_garbage_reaches_the_subscriber_as_decode_errors() {
    let lcm = memq();
    let mut subscription = lcm.subscribe("pvla/test/garbage").await.unwrap();
    let valid = codec::encode(&common::execute_request().into()).unwrap();
    lcm.publish_raw("pvla/test/garbage", &valid[..valid.len() - 3])
        .unwrap();
    lcm.publish_raw("pvla/test/garbage", &[1, 2, 3]).unwrap();
    let mut foreign = valid.clone();
    foreign[3] ^= 0x5a;
    lcm.publish_raw("pvla/test/garbage", &foreign).unwrap();
    for _ in 0..3 {
        let err = subscription.recv_timeout(WAIT).await.unwrap_err();
        assert!(
            matches!(
                err,
                TransportError::Decode { .. } | TransportError::UnknownMessageType { .. }
            ),
            "{err}"
        );
    }
}

#[test]
fn the_blocking_facade_opens_lcm_from_config() {
    let transport = BlockingTransport::open(&TransportConfig {
        kind: Backend::Lcm,
        lcm: LcmConfig {
            url: "memq://".into(),
        },
        ..TransportConfig::default()
    })
    .unwrap();
    assert_eq!(transport.backend(), "lcm");
    common::assert_serves_execute(&transport, "pvla/test/blocking", executor_handler());
    let err = BlockingTransport::open(&TransportConfig {
        kind: Backend::Lcm,
        lcm: LcmConfig {
            url: "bogus://nowhere".into(),
        },
        ..TransportConfig::default()
    })
    .err()
    .unwrap();
    assert!(err.to_string().contains("bogus://nowhere"), "{err}");
}

/// Runs `test` of this binary again inside a new user + network namespace
/// whose loopback carries multicast, and asserts it passed there.
fn run_in_namespace(test: &str) {
    let exe = std::env::current_exe().unwrap();
    let script = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec \"$0\" --exact \"$1\" --nocapture --test-threads=1";
    let output = Command::new("unshare")
        .args(["-rn", "sh", "-c", script])
        .arg(&exe)
        .arg(test)
        .env(IN_NAMESPACE, "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "{test} in a network namespace failed:\n{stdout}\n{stderr}"
    );
    // The harness prints the child's own result; make sure it ran for real.
    assert!(
        stdout.contains(&format!("RAN {test}")),
        "{test} did not run:\n{stdout}\n{stderr}"
    );
}

fn in_namespace() -> bool {
    std::env::var(IN_NAMESPACE).is_ok()
}

fn namespaces_available() -> bool {
    Command::new("unshare")
        .args([
            "-rn",
            "sh",
            "-c",
            "ip link set lo up && ip route add 224.0.0.0/4 dev lo",
        ])
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn udpm_between_two_instances_in_a_private_namespace() {
    if in_namespace()
        || common::require(
            "unshare -rn (user and network namespaces) and ip",
            namespaces_available(),
        )
    {
        if !in_namespace() {
            return run_in_namespace("udpm_between_two_instances_in_a_private_namespace");
        }
    } else {
        return;
    }
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        // A receive buffer that holds a whole observation's fragments (the
        // kernel default of about 200 KB drops most of them).
        let url = format!("{UDPM}&recv_buf_size=4194304");
        let a = LcmTransport::open(&LcmConfig { url: url.clone() }).unwrap();
        let b = LcmTransport::open(&LcmConfig { url }).unwrap();
        let mut subscription = b.subscribe("pvla/test/udpm").await.unwrap();
        // A 640x480 RGB-D observation (2.1 MB) travels in LC03 fragments.
        let mut messages = common::samples();
        messages.push(common::observation(640, 480).into());
        for m in &messages {
            a.publish("pvla/test/udpm", m).await.unwrap();
        }
        for m in &messages {
            assert_eq!(&subscription.recv_timeout(WAIT).await.unwrap().message, m);
        }
        let _service = b
            .serve("pvla/test/udpm/execute", executor_handler())
            .await
            .unwrap();
        match a
            .request(
                "pvla/test/udpm/execute",
                &common::execute_request().into(),
                WAIT,
            )
            .await
            .unwrap()
        {
            Message::ExecuteResult(r) => assert!(r.step.done),
            other => panic!("{other:?}"),
        }
    });
    println!("RAN udpm_between_two_instances_in_a_private_namespace");
}

const HANGING_SERVER_ENV: &str = "PVLA_TEST_LCM_HANGING_SERVER";

/// Not a test on its own: the child process of
/// `udpm_server_killed_mid_request_gives_a_timeout`, serving a key and never answering.
#[test]
#[ignore = "child process of a killed-server test; run by it"]
fn lcm_hanging_server_child() {
    if std::env::var(HANGING_SERVER_ENV).is_err() {
        return;
    }
    let transport = BlockingTransport::open(&TransportConfig {
        kind: Backend::Lcm,
        lcm: LcmConfig { url: UDPM.into() },
        ..TransportConfig::default()
    })
    .unwrap();
    hanging::serve_forever(&transport);
}

#[test]
fn udpm_server_killed_mid_request_gives_a_timeout() {
    if in_namespace()
        || common::require(
            "unshare -rn (user and network namespaces) and ip",
            namespaces_available(),
        )
    {
        if !in_namespace() {
            return run_in_namespace("udpm_server_killed_mid_request_gives_a_timeout");
        }
    } else {
        return;
    }
    let server =
        hanging::HangingServer::start("lcm_hanging_server_child", (HANGING_SERVER_ENV, "1"));
    let client = BlockingTransport::open(&TransportConfig {
        kind: Backend::Lcm,
        lcm: LcmConfig { url: UDPM.into() },
        ..TransportConfig::default()
    })
    .unwrap();
    let watcher = std::thread::spawn(move || server.kill_after_request());
    let err = client
        .request(
            hanging::KEY,
            &common::execute_request().into(),
            Duration::from_secs(3),
        )
        .unwrap_err();
    assert!(watcher.join().unwrap(), "the server never got the request");
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
    println!("RAN udpm_server_killed_mid_request_gives_a_timeout");
}

#[test]
fn a_python_lcm_peer_exchanges_every_kind_over_udpm() {
    if !in_namespace() {
        let ready = common::require(
            "unshare -rn (user and network namespaces) and ip",
            namespaces_available(),
        ) && common::require(
            "python3 with the PyPI lcm package",
            common::python_has("lcm"),
        ) && common::require(
            "lcm-gen",
            Command::new("lcm-gen").arg("--version").output().is_ok(),
        );
        if ready {
            run_in_namespace("a_python_lcm_peer_exchanges_every_kind_over_udpm");
        }
        return;
    }
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let generated = tempfile::tempdir().unwrap();
    let mut lcm_gen = Command::new("lcm-gen");
    lcm_gen.arg("-p").arg("--ppath").arg(generated.path());
    for entry in std::fs::read_dir(manifest.join("lcmtypes")).unwrap() {
        lcm_gen.arg(entry.unwrap().path());
    }
    assert!(lcm_gen.status().unwrap().success(), "lcm-gen -p");

    let transport = BlockingTransport::open(&TransportConfig {
        kind: Backend::Lcm,
        lcm: LcmConfig { url: UDPM.into() },
        ..TransportConfig::default()
    })
    .unwrap();
    let mut from_python = transport.subscribe("pvla/interop/python").unwrap();
    let mut echoes = transport.subscribe("pvla/interop/echo").unwrap();
    let mut messages = common::samples();
    messages.push(common::observation(64, 48).into());
    let mut child = Command::new("python3")
        .arg(manifest.join("tests/python/lcm_peer.py"))
        .arg(generated.path())
        .arg(UDPM)
        .arg(messages.len().to_string())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut line = move || lines.next().expect("the python peer ended early").unwrap();
    assert_eq!(line(), "READY");

    for m in &messages {
        transport.publish("pvla/interop/rust", m).unwrap();
    }
    for m in &messages {
        let got = line();
        let json: serde_json::Value =
            serde_json::from_str(got.strip_prefix("GOT ").unwrap()).unwrap();
        summary::assert_same(&json, &summary::summary(m), m.kind().as_str());
    }
    // What the generated Python classes decoded and re-encoded, every kind.
    for m in &messages {
        let echo = echoes.recv_timeout(WAIT).unwrap().message;
        assert_eq!(&echo, m, "{}: the Python echo differs", m.kind());
    }
    for _ in 0..5 {
        let sent = line();
        let want: serde_json::Value =
            serde_json::from_str(sent.strip_prefix("SENT ").unwrap()).unwrap();
        let got = from_python.recv_timeout(WAIT).unwrap().message;
        summary::assert_same(&summary::summary(&got), &want, got.kind().as_str());
    }
    let request = common::execute_request();
    match transport
        .request("pvla/interop/execute", &request.clone().into(), WAIT)
        .unwrap()
    {
        Message::ExecuteResult(r) => {
            assert_eq!(r.header.frame_id, "python");
            assert!(r.step.done);
            assert_eq!(r.step.failure, None);
            let [pvla_interface::Command::JointTrajectory(t)] = &r.step.commands[..] else {
                panic!("expected one joint trajectory, got {:?}", r.step.commands);
            };
            assert_eq!(t.joint_names, request.request.robot.joint_names);
            assert_eq!(t.positions, vec![request.request.robot.positions.clone()]);
            assert_eq!(r.step.timings.execution_s, 0.75);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(line(), "REPLIED");
    assert!(child.wait().unwrap().success());
    println!("RAN a_python_lcm_peer_exchanges_every_kind_over_udpm");
}
