//! Two Zenoh peers on loopback (explicit endpoints, multicast scouting off):
//! publish/subscribe in both start orders, request/reply, and the faults:
//! garbage payloads, no server, a server killed mid-request.
#![allow(clippy::unwrap_used)]
#![cfg(feature = "zenoh")]

mod common;
#[path = "common/hanging.rs"]
mod hanging;

use pvla_test_support::free_port;
use std::time::Duration;

use pvla_transport::zenoh::ZenohTransport;
use pvla_transport::{
    BlockingTransport, ExecuteResult, Header, Heartbeat, Message, Transport, TransportConfig,
    TransportError, ZenohConfig, msgpack,
};

const WAIT: Duration = Duration::from_secs(10);

fn listener_config(port: u16) -> ZenohConfig {
    ZenohConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohConfig::default()
    }
}

fn connector_config(port: u16) -> ZenohConfig {
    ZenohConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohConfig::default()
    }
}

#[test]
fn the_session_config_is_peer_mode_without_multicast() {
    let config = pvla_transport::zenoh::zenoh_config(&listener_config(7447)).unwrap();
    assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
    assert_eq!(
        config.get_json("scouting/multicast/enabled").unwrap(),
        "false"
    );
    assert_eq!(
        config.get_json("listen/endpoints").unwrap(),
        "[\"tcp/127.0.0.1:7447\"]"
    );
    assert_eq!(config.get_json("connect/endpoints").unwrap(), "[]");
    let bad = ZenohConfig {
        listen: vec!["127.0.0.1:7447".into()],
        ..ZenohConfig::default()
    };
    let err = pvla_transport::zenoh::zenoh_config(&bad).unwrap_err();
    assert!(err.to_string().contains("127.0.0.1:7447"), "{err}");
    let missing = ZenohConfig {
        config_file: Some("/nonexistent/zenoh.json5".into()),
        ..ZenohConfig::default()
    };
    let err = pvla_transport::zenoh::zenoh_config(&missing).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent/zenoh.json5"),
        "{err}"
    );
}

#[test]
fn a_config_file_is_the_base_and_scouting_stays_off() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("zenoh.json5");
    std::fs::write(
        &path,
        r#"{ mode: "client", scouting: { multicast: { enabled: true } }, connect: { endpoints: ["tcp/127.0.0.1:9"] } }"#,
    )
    .unwrap();
    let settings = ZenohConfig {
        config_file: Some(path),
        listen: vec!["tcp/127.0.0.1:7448".into()],
        ..ZenohConfig::default()
    };
    let config = pvla_transport::zenoh::zenoh_config(&settings).unwrap();
    assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
    assert_eq!(
        config.get_json("scouting/multicast/enabled").unwrap(),
        "false"
    );
    // The file's connect endpoint stays; listen is replaced.
    assert_eq!(
        config.get_json("connect/endpoints").unwrap(),
        "[\"tcp/127.0.0.1:9\"]"
    );
    assert_eq!(
        config.get_json("listen/endpoints").unwrap(),
        "[\"tcp/127.0.0.1:7448\"]"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscriber_started_before_the_publisher_gets_every_message() {
    let port = free_port();
    let subscriber_side = ZenohTransport::open(&listener_config(port)).await.unwrap();
    let mut subscription = subscriber_side.subscribe("pvla/test/before").await.unwrap();
    let publisher = ZenohTransport::open(&connector_config(port)).await.unwrap();
    publisher
        .wait_for_subscribers("pvla/test/before", WAIT)
        .await
        .unwrap();
    let mut samples = common::samples();
    samples.push(common::observation(640, 480).into());
    for message in &samples {
        publisher
            .publish("pvla/test/before", message)
            .await
            .unwrap();
    }
    for message in &samples {
        let got = subscription.recv_timeout(WAIT).await.unwrap();
        assert_eq!(got.key, "pvla/test/before");
        assert_eq!(&got.message, message);
    }
    assert_eq!(subscription.dropped(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscriber_started_after_the_publisher_gets_what_follows() {
    let port = free_port();
    let publisher = ZenohTransport::open(&listener_config(port)).await.unwrap();
    let key = "pvla/test/after";
    let (published, mut progress) = tokio::sync::watch::channel(0u64);
    let beats = tokio::spawn(async move {
        for sequence in 0..5000u64 {
            let beat = Heartbeat {
                header: Header::now("test"),
                node: "publisher".into(),
                sequence,
            };
            if publisher.publish(key, &beat.into()).await.is_err() {
                break;
            }
            let _ = published.send(sequence);
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    });
    // Let the publisher run alone first: five heartbeats go to nobody.
    progress.wait_for(|&sequence| sequence >= 5).await.unwrap();
    let late = ZenohTransport::open(&connector_config(port)).await.unwrap();
    let mut subscription = late.subscribe(key).await.unwrap();
    let first = match subscription.recv_timeout(WAIT).await.unwrap().message {
        Message::Heartbeat(h) => h.sequence,
        other => panic!("{other:?}"),
    };
    assert!(
        first > 5,
        "the late subscriber cannot see what was published before it: {first}"
    );
    for expected in first + 1..first + 5 {
        match subscription.recv_timeout(WAIT).await.unwrap().message {
            Message::Heartbeat(h) => assert_eq!(h.sequence, expected),
            other => panic!("{other:?}"),
        }
    }
    beats.abort();
}

fn executor_handler() -> pvla_transport::RequestHandler {
    Box::new(|message| match message {
        Message::ExecuteRequest(r) => {
            let mut result = common::execute_result();
            result.step.done = r.request.targets.len() == 2;
            result.step.failure = None;
            Ok(result.into())
        }
        Message::Observation(o) => Ok(o.into()),
        other => Err(format!(
            "this service takes execute requests, not {}",
            other.kind()
        )),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_reply_round_trips_and_remote_errors() {
    let port = free_port();
    let server = ZenohTransport::open(&listener_config(port)).await.unwrap();
    let _service = server
        .serve("pvla/test/execute", executor_handler())
        .await
        .unwrap();
    let client = ZenohTransport::open(&connector_config(port)).await.unwrap();
    client
        .wait_for_service("pvla/test/execute", WAIT)
        .await
        .unwrap();

    let reply = client
        .request("pvla/test/execute", &common::execute_request().into(), WAIT)
        .await
        .unwrap();
    match reply {
        Message::ExecuteResult(ExecuteResult { header, step }) => {
            assert!(step.done);
            assert_ne!(header.correlation_id, 0);
        }
        other => panic!("{other:?}"),
    }

    let observation: Message = common::observation(640, 480).into();
    let echoed = client
        .request("pvla/test/execute", &observation, WAIT)
        .await
        .unwrap();
    match (&echoed, &observation) {
        (Message::Observation(a), Message::Observation(b)) => {
            assert_eq!(a.observation, b.observation)
        }
        other => panic!("{other:?}"),
    }

    let err = client
        .request("pvla/test/execute", &common::heartbeat().into(), WAIT)
        .await
        .unwrap_err();
    assert!(
        matches!(&err, TransportError::Remote { message, .. } if message.contains("not heartbeat")),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_payloads_reach_the_subscriber_as_decode_errors() {
    let port = free_port();
    let receiver = ZenohTransport::open(&listener_config(port)).await.unwrap();
    let mut subscription = receiver.subscribe("pvla/test/garbage").await.unwrap();
    let sender = ZenohTransport::open(&connector_config(port)).await.unwrap();
    sender
        .wait_for_subscribers("pvla/test/garbage", WAIT)
        .await
        .unwrap();
    let valid = msgpack::encode(&common::observation(8, 6).into()).unwrap();
    let payloads: Vec<Vec<u8>> = vec![
        vec![0xde, 0xad, 0xbe, 0xef, 0x00, 0x13],
        valid[..valid.len() / 2].to_vec(),
        Vec::new(),
    ];
    for payload in &payloads {
        sender
            .session()
            .put("pvla/test/garbage", payload.clone())
            .await
            .unwrap();
    }
    for _ in &payloads {
        let err = subscription.recv_timeout(WAIT).await.unwrap_err();
        assert!(matches!(err, TransportError::Decode { .. }), "{err}");
    }
    // A valid message after the garbage still arrives.
    sender
        .publish("pvla/test/garbage", &common::heartbeat().into())
        .await
        .unwrap();
    assert_eq!(
        subscription.recv_timeout(WAIT).await.unwrap().message,
        common::heartbeat().into()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_nobody_serves_times_out() {
    let client = ZenohTransport::open(&ZenohConfig::default()).await.unwrap();
    let err = client
        .request(
            "pvla/test/nobody",
            &common::heartbeat().into(),
            Duration::from_millis(300),
        )
        .await
        .unwrap_err();
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
}

const HANGING_SERVER_ENV: &str = "PVLA_TEST_ZENOH_HANGING_SERVER_PORT";

/// Not a test on its own: the child process of
/// `a_server_killed_mid_request_gives_a_timeout`, which serves a key and
/// never answers.
#[test]
#[ignore = "child process of a killed-server test; run by it"]
fn hanging_server_child() {
    let Ok(port) = std::env::var(HANGING_SERVER_ENV) else {
        return;
    };
    let transport = BlockingTransport::open(&TransportConfig {
        zenoh: listener_config(port.parse().unwrap()),
        ..TransportConfig::default()
    })
    .unwrap();
    hanging::serve_forever(&transport);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_killed_mid_request_gives_a_timeout() {
    let port = free_port();
    let server = hanging::HangingServer::start(
        "hanging_server_child",
        (HANGING_SERVER_ENV, &port.to_string()),
    );
    let client = ZenohTransport::open(&connector_config(port)).await.unwrap();
    client.wait_for_service(hanging::KEY, WAIT).await.unwrap();
    let request = tokio::spawn(async move {
        client
            .request(
                hanging::KEY,
                &common::heartbeat().into(),
                Duration::from_secs(3),
            )
            .await
    });
    let saw_request = tokio::task::spawn_blocking(move || server.kill_after_request())
        .await
        .unwrap();
    assert!(saw_request, "the server never got the request");
    let err = request.await.unwrap().unwrap_err();
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
}

#[test]
fn the_blocking_facade_publishes_subscribes_and_requests() {
    let transport = BlockingTransport::open(&TransportConfig::default()).unwrap();
    assert_eq!(transport.backend(), "zenoh");
    let mut subscription = transport.subscribe("pvla/test/blocking").unwrap();
    transport
        .publish("pvla/test/blocking", &common::heartbeat().into())
        .unwrap();
    assert_eq!(
        subscription.recv_timeout(WAIT).unwrap().message,
        common::heartbeat().into()
    );
    common::assert_serves_execute(&transport, "pvla/test/blocking/execute", executor_handler());
    let err = subscription
        .recv_timeout(Duration::from_millis(50))
        .unwrap_err();
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
}
