//! Round trip of a policy call on loopback, two ways in the same run:
//!
//! - `openpi_websocket`: `PolicyClient::infer` of a pi0.5-DROID-shaped
//!   observation (two 224x224x3 uint8 images, 7 joints, gripper, prompt)
//!   to the Rust openpi server, whose policy answers a (15, 8) float32
//!   chunk: encode, websocket frame out, decode on the server, encode the
//!   reply, frame back, decode.
//! - `remote_zenoh_loopback`: `RemoteExecutor::execute` over Zenoh (two
//!   sessions in this process, TCP 127.0.0.1, multicast scouting off) with
//!   a request whose observation carries the same image bytes (one
//!   448x224 RGB image), answered by the reachability executor.
//!
//! Besides criterion's estimate, each prints p50 and p99 over 500 timed
//! calls. Run: `cargo bench --bench openpi`.
#![allow(clippy::unwrap_used)]

mod common;

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::ServedReachability;
use criterion::{Criterion, criterion_group, criterion_main};
use pointing_vla::conformance::valid_request;
use pointing_vla::execution::Executor;
use pvla_interface::{CameraModel, Observation, RgbImage};
use pvla_openpi::codec::{NdArray, Value};
use pvla_openpi::server::{Policy, PolicyServer};
use pvla_openpi::{ClientOptions, PolicyClient};

/// Answers every observation with the same (15, 8) chunk.
struct ConstantChunk(Value);

impl Policy for ConstantChunk {
    fn infer(&mut self, _observation: &Value) -> Result<Value, String> {
        Ok(self.0.clone())
    }
}

fn droid_observation() -> Value {
    let image = |seed: usize| {
        let data: Vec<u8> = (0..224 * 224 * 3)
            .map(|i| ((i * 31 + seed) % 251) as u8)
            .collect();
        Value::NdArray(NdArray::from_u8(vec![224, 224, 3], data).unwrap())
    };
    Value::map([
        ("observation/exterior_image_1_left", image(1)),
        ("observation/wrist_image_left", image(2)),
        (
            "observation/joint_position",
            Value::NdArray(NdArray::from_f64(vec![7], &[0.1; 7]).unwrap()),
        ),
        (
            "observation/gripper_position",
            Value::NdArray(NdArray::from_f64(vec![1], &[0.0]).unwrap()),
        ),
        ("prompt", Value::Str("put the carrot on the plate".into())),
    ])
}

fn percentiles(name: &str, mut call: impl FnMut()) {
    let mut times: Vec<f64> = (0..500)
        .map(|_| {
            let t = Instant::now();
            call();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    times.sort_by(f64::total_cmp);
    println!(
        "{name}: p50 {:.0} us, p99 {:.0} us over {} calls",
        times[times.len() / 2],
        times[times.len() * 99 / 100],
        times.len()
    );
}

fn policy_round_trip(c: &mut Criterion) {
    let actions: Vec<f32> = (0..120).map(|i| i as f32 / 120.0).collect();
    let reply = Value::map([(
        "actions",
        Value::NdArray(NdArray::from_f32(vec![15, 8], &actions).unwrap()),
    )]);
    let server = PolicyServer::serve(
        "127.0.0.1:0",
        Arc::new(move || Box::new(ConstantChunk(reply.clone()))),
    )
    .unwrap();
    let mut client = PolicyClient::connect(&server.uri(), &ClientOptions::default()).unwrap();
    let observation = droid_observation();
    let Some(Value::NdArray(a)) = client.infer(&observation).unwrap().get("actions").cloned()
    else {
        panic!("no actions");
    };
    assert_eq!(a.shape(), [15, 8]);

    let config = serde_json::json!({"center": [0.3, 0.0, 0.1], "radius": 0.5});
    let key = format!("pvla/executor/openpibench{}", std::process::id());
    let mut served = ServedReachability::start(&config, &key);
    let remote = &mut served.remote;
    let mut request = valid_request(&remote.describe().slots).unwrap();
    request.observation = Some(Observation {
        rgb: RgbImage {
            width: 448,
            height: 224,
            data: (0..448 * 224 * 3).map(|i| (i % 251) as u8).collect(),
        },
        depth: None,
        camera: CameraModel::pinhole(
            (448, 224),
            [300.0, 300.0],
            [224.0, 112.0],
            ([0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]),
        ),
        robot: request.robot.clone(),
        instruction: "put the carrot on the plate".into(),
        fields: Default::default(),
    });
    assert!(remote.execute(&request).unwrap().done);

    percentiles(
        "openpi_websocket (two 224x224x3 images, (15, 8) reply)",
        || {
            client.infer(&observation).unwrap();
        },
    );
    percentiles("remote_zenoh_loopback (448x224 image request)", || {
        remote.execute(&request).unwrap();
    });

    let mut group = c.benchmark_group("policy_round_trip");
    group.measurement_time(Duration::from_secs(4));
    group.bench_function("openpi_websocket", |b| {
        b.iter(|| client.infer(black_box(&observation)).unwrap())
    });
    group.bench_function("remote_zenoh_loopback", |b| {
        b.iter(|| remote.execute(black_box(&request)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, policy_round_trip);
criterion_main!(benches);
