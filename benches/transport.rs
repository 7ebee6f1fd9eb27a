//! Transport benchmarks: encode/decode throughput of the msgpack (Zenoh) and
//! LCM codecs, and request/reply round trips on loopback for a SpatialTarget
//! and a 640x480 RGB-D Observation over Zenoh and (feature `lcm`) over LCM.
//!
//! Round trips echo the request back, so the payload crosses twice. Besides
//! criterion's mean/median, every single round trip is recorded
//! (`iter_custom`) and p50/p99 are printed at the end.
//!
//! With feature `lcm` the whole bench re-executes itself inside a private
//! network namespace (`unshare -rn`, multicast routed on its loopback), so
//! LCM's udpm runs on a real bus without touching the host network; Zenoh
//! then runs on that namespace's 127.0.0.1, side by side.
//!
//! `cargo bench --bench transport [--features lcm]`
#![allow(clippy::unwrap_used)]

use pvla_test_support::free_port;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use pointing_vla::contracts::{
    CameraModel, DepthImage, GeometryKind, Observation, Pose, RgbImage, RobotState,
};
use pointing_vla::transport::zenoh::ZenohTransport;
use pointing_vla::transport::{
    Header, Message, ObservationMsg, SpatialTarget, Transport, ZenohConfig, msgpack,
};

fn spatial_target() -> Message {
    SpatialTarget {
        header: Header::now("camera"),
        slot: "place".into(),
        head: "pointing".into(),
        kind: GeometryKind::Point,
        image_point: [0.625, 0.4375],
        heatmap: None,
        trajectory: None,
        robot_position: Some([0.31, -0.05, 0.02]),
    }
    .into()
}

fn observation() -> Message {
    let (w, h) = (640u32, 480u32);
    let n = (w * h) as usize;
    ObservationMsg {
        header: Header::now("3rd_view_camera"),
        observation: Observation {
            rgb: RgbImage {
                width: w,
                height: h,
                data: (0..n * 3).map(|i| (i * 7 % 251) as u8).collect(),
            },
            depth: Some(DepthImage {
                width: w,
                height: h,
                data: (0..n).map(|i| 0.5 + (i % 97) as f32 * 0.01).collect(),
            }),
            camera: CameraModel::pinhole(
                (w, h),
                [623.588, 623.588],
                [319.501, 239.545],
                ([0.0, -0.16, 0.36], [-0.0926, 0.3589, 0.2321, 0.8993]),
            ),
            robot: RobotState {
                joint_names: (0..6).map(|i| format!("joint{i}")).collect(),
                positions: vec![0.1; 6],
                end_effector: Some(Pose {
                    position: [0.25, 0.0, 0.18],
                    orientation_xyzw: [
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                    ],
                }),
            },
            instruction: "put the spoon on the towel".into(),
            fields: BTreeMap::from([("source".to_string(), "the spoon".to_string())]),
        },
    }
    .into()
}

/// Every individual round trip of one benchmark, for percentiles.
#[derive(Default)]
struct Samples(Mutex<Vec<(String, Vec<Duration>)>>);

impl Samples {
    fn record(&self, name: &str, d: Vec<Duration>) {
        let mut all = self.0.lock().unwrap();
        match all.iter_mut().find(|(n, _)| n == name) {
            Some((_, v)) => v.extend(d),
            None => all.push((name.to_string(), d)),
        }
    }

    fn print(&self) {
        println!("\nround trip percentiles (all recorded iterations, warm-up included):");
        println!(
            "{:<44} {:>8} {:>12} {:>12} {:>12}",
            "benchmark", "n", "p50", "p99", "max"
        );
        for (name, v) in self.0.lock().unwrap().iter_mut() {
            v.sort_unstable();
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            println!(
                "{name:<44} {:>8} {:>12.1?} {:>12.1?} {:>12.1?}",
                v.len(),
                at(0.50),
                at(0.99),
                v[v.len() - 1]
            );
        }
    }
}

fn codecs(c: &mut Criterion) {
    let mut group = c.benchmark_group("codec");
    for (name, message) in [
        ("spatial_target", spatial_target()),
        ("observation_640x480", observation()),
    ] {
        let bytes = msgpack::encode(&message).unwrap();
        group.throughput(Throughput::Bytes(bytes.len() as u64));
        group.bench_function(BenchmarkId::new("msgpack_encode", name), |b| {
            b.iter(|| msgpack::encode(std::hint::black_box(&message)).unwrap())
        });
        group.bench_function(BenchmarkId::new("msgpack_decode", name), |b| {
            b.iter(|| msgpack::decode(std::hint::black_box(&bytes)).unwrap())
        });
        #[cfg(feature = "lcm")]
        {
            use pointing_vla::transport::lcm::codec;
            let bytes = codec::encode(&message).unwrap();
            group.throughput(Throughput::Bytes(bytes.len() as u64));
            group.bench_function(BenchmarkId::new("lcm_encode", name), |b| {
                b.iter(|| codec::encode(std::hint::black_box(&message)).unwrap())
            });
            group.bench_function(BenchmarkId::new("lcm_decode", name), |b| {
                b.iter(|| codec::decode(std::hint::black_box(&bytes)).unwrap())
            });
        }
    }
    group.finish();
}

fn round_trips(
    c: &mut Criterion,
    runtime: &tokio::runtime::Runtime,
    backend: &str,
    client: Arc<dyn Transport>,
    samples: &Samples,
) {
    let mut group = c.benchmark_group(format!("round_trip_{backend}"));
    for (name, message) in [
        ("spatial_target", spatial_target()),
        ("observation_640x480", observation()),
    ] {
        let id = format!("round_trip_{backend}/{name}");
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let (total, each) = runtime.block_on(async {
                    let mut each = Vec::with_capacity(iters as usize);
                    for _ in 0..iters {
                        let start = Instant::now();
                        let reply = client
                            .request("pvla/bench/echo", &message, Duration::from_secs(10))
                            .await;
                        each.push(start.elapsed());
                        assert_eq!(reply.unwrap().kind(), message.kind());
                    }
                    (each.iter().sum::<Duration>(), each)
                });
                samples.record(&id, each);
                total
            })
        });
    }
    group.finish();
}

fn echo() -> pointing_vla::transport::RequestHandler {
    Box::new(Ok)
}

/// Re-executes this bench in a private network namespace (feature `lcm`).
#[cfg(feature = "lcm")]
fn enter_namespace() {
    const MARK: &str = "PVLA_BENCH_IN_NETNS";
    if std::env::var(MARK).is_ok() {
        return;
    }
    let script = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"";
    let status = std::process::Command::new("unshare")
        .args(["-rn", "sh", "-c", script])
        .args(std::env::args_os())
        .env(MARK, "1")
        .status()
        .expect("the lcm bench needs `unshare -rn` to make a private network namespace");
    std::process::exit(status.code().unwrap_or(1));
}

fn main() {
    #[cfg(feature = "lcm")]
    enter_namespace();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let samples = Samples::default();
    let mut c = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
        .configure_from_args();

    codecs(&mut c);

    let port = free_port();
    let (server, client, _service) = runtime.block_on(async {
        let server = ZenohTransport::open(&ZenohConfig {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohConfig::default()
        })
        .await
        .unwrap();
        let service = server.serve("pvla/bench/echo", echo()).await.unwrap();
        let client = ZenohTransport::open(&ZenohConfig {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohConfig::default()
        })
        .await
        .unwrap();
        client
            .wait_for_service("pvla/bench/echo", Duration::from_secs(10))
            .await
            .unwrap();
        (server, client, service)
    });
    round_trips(&mut c, &runtime, "zenoh", Arc::new(client), &samples);
    drop(server);

    #[cfg(feature = "lcm")]
    {
        use pointing_vla::transport::LcmConfig;
        use pointing_vla::transport::lcm::LcmTransport;
        // Two instances, as two processes would have; a receive buffer that
        // holds a whole observation's fragments.
        let url = "udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304".to_string();
        let server = LcmTransport::open(&LcmConfig { url: url.clone() }).unwrap();
        let _lcm_service = runtime
            .block_on(server.serve("pvla/bench/echo", echo()))
            .unwrap();
        let client = LcmTransport::open(&LcmConfig { url }).unwrap();
        round_trips(&mut c, &runtime, "lcm_udpm", Arc::new(client), &samples);
    }

    c.final_summary();
    samples.print();
}
