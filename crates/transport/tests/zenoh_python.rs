//! Interop with a real Python Zenoh peer (PyPI `eclipse-zenoh` + `msgpack`,
//! `tests/python/zenoh_peer.py`, a decoder written from the README's wire
//! description of schema 2): it decodes every message kind the Rust side
//! publishes, with every optional present and absent, and prints what it
//! read, which is compared with what was sent; and its queryable answers a
//! Rust `execute_request` with an `execute_result` built from what it read.
//! Mandatory under CI=true; elsewhere skipped, loudly, when python3 or the
//! packages are missing.
#![allow(clippy::unwrap_used)]
#![cfg(feature = "zenoh")]

mod common;
#[path = "common/summary.rs"]
#[allow(dead_code)]
mod summary;
#[path = "common/zenoh_summary.rs"]
mod zenoh_summary;

use pvla_test_support::free_port;
use std::io::{BufRead, BufReader, Lines};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

use pvla_interface::{
    CollisionSource, CollisionWorld, Command as RobotCommand, EpisodeSpec, Evaluation,
    GripperAction, GripperCommand, JointTrajectory, WorldDescription,
};
use pvla_transport::zenoh::ZenohTransport;
use pvla_transport::{
    CommandMsg, DescriptionMsg, EpisodeSpecMsg, EvaluationMsg, Message, MessageKind, Transport,
    ZenohConfig,
};

const WAIT: Duration = Duration::from_secs(20);

fn script() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/zenoh_peer.py")
}

const INSTALL: &str = "python3 -m pip install eclipse-zenoh==1.10.2 msgpack==1.2.4";

/// Whether python3 can import `zenoh` and `msgpack` (the test is skipped
/// without, and fails under `CI=true`).
fn python_ready(test: &str) -> bool {
    common::require(
        &format!("the python zenoh peer for {test} (python3 with zenoh, msgpack: {INSTALL})"),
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

/// Every sample, plus what makes each optional appear both present and
/// absent and each command kind travel alone: the messages the subscriber
/// test publishes.
fn interop_messages() -> Vec<Message> {
    let mut messages = common::samples();
    for (i, command) in common::commands().into_iter().enumerate() {
        messages.push(
            CommandMsg {
                header: common::header("base_link", 100 + i as i64),
                command,
            }
            .into(),
        );
    }
    let mut bare = common::execute_request();
    bare.header = common::header("base_link", -5);
    bare.request.step = 3;
    bare.request.observation = None;
    bare.request.robot.end_effector = None;
    bare.request.collision = CollisionWorld::empty();
    for t in &mut bare.request.targets {
        t.grasp = None;
        t.orientation_xyzw = None;
    }
    messages.push(bare.into());
    let mut sim = common::execute_request();
    sim.request.collision.source = CollisionSource::Simulator;
    messages.push(sim.into());
    messages.push(
        EpisodeSpecMsg {
            header: common::header("", 110),
            episode: EpisodeSpec {
                task: "cube_in_bowl".into(),
                episode: 0,
                seed: None,
            },
        }
        .into(),
    );
    messages.push(
        EvaluationMsg {
            header: common::header("", 111),
            evaluation: Evaluation {
                success: true,
                failure: None,
                facts: Default::default(),
                time_s: 3.5,
            },
        }
        .into(),
    );
    messages.push(
        DescriptionMsg::world(
            common::header("", 112),
            2,
            &WorldDescription {
                name: "widowx-sim".into(),
                version: "0.3".into(),
                tasks: vec!["spoon_on_towel".into(), "cube_in_bowl".into()],
                suites: Default::default(),
                commands: pvla_interface::CommandKind::ALL.to_vec(),
                robot: "widowx_250s".into(),
                joint_names: common::robot().joint_names,
                control_hz: 5.0,
                camera: common::camera(640, 480),
                capabilities: vec!["collision_boxes".into(), "grasp_hint".into()],
            },
        )
        .into(),
    );
    messages.push(common::observation(640, 480).into());
    for kind in MessageKind::ALL {
        assert!(
            messages.iter().any(|m| m.kind() == kind),
            "no {kind} message for the python peer"
        );
    }
    messages
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_subscriber_decodes_every_message_kind() {
    if !python_ready("a_python_subscriber_decodes_every_message_kind") {
        return;
    }
    let port = free_port();
    let rust = ZenohTransport::open(&listener(port)).await.unwrap();
    let messages = interop_messages();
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
        summary::assert_same(
            &got,
            &zenoh_summary::summary(message),
            message.kind().as_str(),
        );
    }
    peer.finish();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_queryable_answers_a_rust_request() {
    if !python_ready("a_python_queryable_answers_a_rust_request") {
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
    assert_eq!(result.header.stamp_ns, request.header.stamp_ns + 1);
    assert_ne!(result.header.correlation_id, 0);
    // The peer answers with what it read of the request.
    let robot = &request.request.robot;
    let step = result.step;
    assert_eq!(
        step.commands,
        vec![
            RobotCommand::JointTrajectory(JointTrajectory {
                joint_names: robot.joint_names.clone(),
                dt: 0.1,
                positions: vec![
                    robot.positions.clone(),
                    robot.positions.iter().map(|p| p + 0.5).collect(),
                ],
            }),
            RobotCommand::Gripper(GripperCommand {
                action: GripperAction::Close,
                force_limit_n: None,
                opening_m: None,
            }),
        ]
    );
    assert!(step.done);
    let failure = step.failure.unwrap();
    assert_eq!(failure.stage, pvla_interface::FailureStage::Place);
    assert_eq!(
        failure.reason,
        "step 0, slots pick+place, pick opening 0.04, depth obstacles table, observation 4x3"
    );
    assert_eq!(step.timings.planning_s, 0.5);
    assert_eq!(step.timings.execution_s, 1.5);
    tokio::task::spawn_blocking(move || {
        let mut peer = peer;
        assert_eq!(peer.line(), "REPLIED");
        peer.finish();
    })
    .await
    .unwrap();
}
