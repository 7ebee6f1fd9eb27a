//! The codec and both protocol sides against PyPI `openpi-client` 0.1.2:
//! byte-for-byte codec vectors in both directions, openpi-client's
//! `WebsocketClientPolicy` against the Rust server, and the Rust client
//! against a Python server built on `websockets` + `msgpack_numpy`
//! (healthz, metadata, pings during a slow reply, a traceback with close
//! 1011, silence past the timeout, the server killed mid-episode).
#![allow(clippy::unwrap_used)]

mod support;

use std::collections::BTreeMap;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use pvla_openpi::codec::{Dtype, NdArray, NpScalar, Value, decode, encode};
use pvla_openpi::server::{Policy, PolicyServer};
use pvla_openpi::{ClientOptions, OpenpiError, PolicyClient, healthz};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
        .collect()
}

fn array(a: Result<NdArray, OpenpiError>) -> Value {
    Value::NdArray(a.unwrap())
}

fn scalar(dtype: Dtype, v: Value) -> Value {
    Value::Scalar(NpScalar::new(dtype, v).unwrap())
}

/// The vectors of `codec_vectors.py`, built in Rust.
fn rust_vectors() -> BTreeMap<&'static str, Value> {
    let image: Vec<u8> = (0..72u32).map(|i| (i % 256) as u8).collect();
    let flipped: Vec<u8> = image.chunks(18).rev().flatten().copied().collect();
    let reply_actions: Vec<f32> = (0..120).map(|i| (i as f32 - 60.0) / 7.0).collect();
    let ints = [
        0i64,
        127,
        128,
        255,
        256,
        65536,
        1 << 32,
        -1,
        -32,
        -33,
        -128,
        -129,
        -40000,
        -(1i64 << 31) - 1,
    ];
    BTreeMap::from([
        (
            "documented",
            Value::map([("a", array(NdArray::from_f32(vec![3], &[0.0, 1.0, 2.0])))]),
        ),
        (
            "observation",
            Value::map([
                (
                    "observation/exterior_image_1_left",
                    array(NdArray::from_u8(vec![4, 6, 3], image.clone())),
                ),
                (
                    "observation/wrist_image_left",
                    array(NdArray::from_u8(vec![4, 6, 3], flipped)),
                ),
                (
                    "observation/joint_position",
                    array(NdArray::from_f64(
                        vec![7],
                        &[0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7],
                    )),
                ),
                (
                    "observation/gripper_position",
                    array(NdArray::from_f64(vec![1], &[0.25])),
                ),
                ("prompt", Value::Str("put the spoon on the towel".into())),
            ]),
        ),
        (
            "dtypes",
            Value::map([
                ("u1", array(NdArray::from_u8(vec![3], vec![0, 1, 255]))),
                (
                    "i4",
                    array(NdArray::from_i32(vec![2, 2], &[i32::MIN, 7, 0, i32::MAX])),
                ),
                (
                    "i8",
                    array(NdArray::from_i64(vec![3], &[i64::MIN, i64::MAX, 3])),
                ),
                (
                    "f4",
                    array(NdArray::from_f32(vec![3], &[1.5, -0.0, f32::INFINITY])),
                ),
                (
                    "f8",
                    array(NdArray::from_f64(vec![2], &[std::f64::consts::PI, -1e300])),
                ),
                (
                    "bool",
                    array(NdArray::from_bool(vec![3], &[true, false, true])),
                ),
            ]),
        ),
        (
            "shapes",
            Value::map([
                ("zero_d", array(NdArray::from_f64(vec![], &[2.5]))),
                ("empty", array(NdArray::from_f32(vec![0, 8], &[]))),
                ("empty_1d", array(NdArray::from_u8(vec![0], vec![]))),
            ]),
        ),
        (
            "scalars",
            Value::map([
                ("f4", scalar(Dtype::F32, Value::Float(1.5))),
                // np.float64 subclasses Python's float: msgpack writes it
                // as a plain float64, not as a numpy scalar.
                ("f8", Value::Float(-2.25)),
                ("i8", scalar(Dtype::I64, Value::Int(-3))),
                ("i4", scalar(Dtype::I32, Value::Int(300))),
                ("u1", scalar(Dtype::U8, Value::Int(200))),
                ("bool", scalar(Dtype::Bool, Value::Bool(true))),
            ]),
        ),
        (
            "reply",
            Value::map([
                (
                    "actions",
                    array(NdArray::from_f32(vec![15, 8], &reply_actions)),
                ),
                (
                    "policy_timing",
                    Value::map([("infer_ms", Value::Float(12.5))]),
                ),
                (
                    "server_timing",
                    Value::map([
                        ("infer_ms", Value::Float(13.0)),
                        ("prev_total_ms", Value::Float(40.25)),
                    ]),
                ),
            ]),
        ),
        (
            "plain",
            Value::map([
                (
                    "ints",
                    Value::Array(ints.iter().map(|&i| Value::Int(i)).collect()),
                ),
                (
                    "nested",
                    Value::map([(
                        "list",
                        Value::Array(vec![
                            Value::Nil,
                            Value::Bool(true),
                            Value::Float(1.25),
                            Value::Str("s".into()),
                            Value::Bin(b"bytes".to_vec()),
                        ]),
                    )]),
                ),
            ]),
        ),
    ])
}

#[test]
fn rust_and_openpi_client_agree_byte_for_byte_on_fixed_vectors() {
    let Some(python) = support::python("codec vectors") else {
        return;
    };
    let script = support::peers_dir().join("codec_vectors.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg("pack")
        .current_dir(support::peers_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let python_vectors: BTreeMap<String, String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let (name, hex) = l.split_once(' ').unwrap();
            (name.to_string(), hex.to_string())
        })
        .collect();
    let rust = rust_vectors();
    assert_eq!(
        python_vectors.keys().collect::<Vec<_>>(),
        rust.keys().collect::<Vec<_>>()
    );
    for (name, value) in &rust {
        let ours = hex(&encode(value));
        assert_eq!(&ours, &python_vectors[*name], "{name}: Rust bytes differ");
        let theirs = decode(&unhex(&python_vectors[*name])).unwrap();
        assert_eq!(&theirs, value, "{name}: Python bytes decode differently");
        let check = Command::new(&python)
            .arg(&script)
            .args(["check", name, &ours])
            .current_dir(support::peers_dir())
            .output()
            .unwrap();
        assert!(
            check.status.success(),
            "{name}: Python decodes the Rust bytes to something else: {}{}",
            String::from_utf8_lossy(&check.stdout),
            String::from_utf8_lossy(&check.stderr)
        );
    }
}

/// Echoes the observation; actions (15, 8) = arange / 100; prompt `fail`
/// fails.
struct EchoPolicy;

impl Policy for EchoPolicy {
    fn metadata(&self) -> Value {
        Value::map([("server", Value::Str("pvla-rust-test".into()))])
    }

    fn infer(&mut self, observation: &Value) -> Result<Value, String> {
        if observation.get("prompt") == Some(&Value::Str("fail".into())) {
            return Err(
                "Traceback (most recent call last):\nRuntimeError: scripted failure".into(),
            );
        }
        let actions: Vec<f32> = (0..120).map(|i| i as f32 / 100.0).collect();
        Ok(Value::map([
            (
                "actions",
                Value::NdArray(NdArray::from_f32(vec![15, 8], &actions).unwrap()),
            ),
            ("echo", observation.clone()),
        ]))
    }
}

#[test]
fn openpi_clients_websocket_policy_talks_to_the_rust_server() {
    let Some(python) = support::python("WebsocketClientPolicy against the Rust server") else {
        return;
    };
    let server = PolicyServer::serve("127.0.0.1:0", Arc::new(|| Box::new(EchoPolicy))).unwrap();
    let out = Command::new(&python)
        .arg(support::peers_dir().join("client_policy.py"))
        .arg(server.uri())
        .current_dir(support::peers_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == "ok",
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn observation(prompt: &str) -> Value {
    let image: Vec<u8> = (0..224 * 224 * 3).map(|i| (i * 7 % 251) as u8).collect();
    Value::map([
        (
            "observation/image",
            Value::NdArray(NdArray::from_u8(vec![224, 224, 3], image.clone()).unwrap()),
        ),
        (
            "observation/wrist_image",
            Value::NdArray(NdArray::from_u8(vec![224, 224, 3], image).unwrap()),
        ),
        (
            "observation/state",
            Value::NdArray(NdArray::from_f32(vec![8], &[0.5; 8]).unwrap()),
        ),
        ("prompt", Value::Str(prompt.into())),
        ("horizon", Value::Int(10)),
        ("dim", Value::Int(7)),
    ])
}

#[test]
fn the_rust_client_talks_to_a_python_openpi_server() {
    let Some(python) = support::python("the Rust client against a Python server") else {
        return;
    };
    let (mut peer, port) = support::Peer::start(&python, "policy_server.py");
    let uri = format!("ws://127.0.0.1:{port}");
    healthz(&uri, Duration::from_secs(5)).unwrap();
    let options = ClientOptions {
        call_timeout: Duration::from_secs(10),
        ..ClientOptions::default()
    };
    let mut client = PolicyClient::connect(&uri, &options).unwrap();
    assert_eq!(
        client.metadata(),
        &Value::map([
            ("server", Value::Str("pvla-test".into())),
            ("action_horizon", scalar(Dtype::I64, Value::Int(15))),
        ])
    );
    let sent = observation("echo");
    let reply = client.infer(&sent).unwrap();
    assert_eq!(reply.get("echo"), Some(&sent));
    let Some(Value::NdArray(actions)) = reply.get("actions") else {
        panic!("{reply:?}");
    };
    assert_eq!(
        (actions.dtype(), actions.shape()),
        (Dtype::F32, &[10, 7][..])
    );
    assert_eq!(actions.to_f64()[69], f64::from(69f32 / 100.0));

    // A reply after a second of the server pinging every 0.1 s (0.5 s
    // timeout): the client answered the pings, or it would be dropped.
    let reply = client.infer(&observation("slow")).unwrap();
    assert!(reply.get("actions").is_some());

    // Traceback + 1011.
    let e = client.infer(&observation("fail")).unwrap_err();
    let OpenpiError::Server {
        close, traceback, ..
    } = &e
    else {
        panic!("{e}");
    };
    assert!(
        traceback.contains("ValueError: scripted failure for the interop test"),
        "{traceback}"
    );
    assert!(close.contains("1011"), "{close}");
    assert!(
        e.to_string().contains("Traceback (most recent call last)"),
        "{e}"
    );

    // Silence past the per-call timeout.
    let quick = ClientOptions {
        call_timeout: Duration::from_millis(400),
        ..ClientOptions::default()
    };
    let mut client = PolicyClient::connect(&uri, &quick).unwrap();
    let started = std::time::Instant::now();
    let e = client.infer(&observation("hang")).unwrap_err();
    assert!(matches!(e, OpenpiError::Timeout { .. }), "{e}");
    assert!(e.to_string().contains("400ms"), "{e}");
    // Not a timing claim: the call must give up, not hang.
    assert!(started.elapsed() < Duration::from_secs(60));

    // Killed mid-episode, then refused.
    let mut client = PolicyClient::connect(&uri, &options).unwrap();
    client.infer(&observation("echo")).unwrap();
    peer.kill();
    let e = client.infer(&observation("echo")).unwrap_err();
    assert!(matches!(e, OpenpiError::Unreachable { .. }), "{e}");
    assert!(
        e.to_string()
            .starts_with("policy unreachable at ws://127.0.0.1:"),
        "{e}"
    );
    let e = PolicyClient::connect(&uri, &options).unwrap_err();
    assert!(matches!(e, OpenpiError::Unreachable { .. }), "{e}");
    assert!(healthz(&uri, Duration::from_secs(1)).is_err());
}
