//! A remote world's round trips over Zenoh on loopback: `observe` of a
//! 640x480 RGB-D observation and `apply` of a small end-effector-delta
//! command, through `RemoteWorld` and `serve_world` (peer mode, multicast
//! scouting off, `tcp/127.0.0.1:<free port>`).
//!
//! `cargo bench --bench remote_world`
#![allow(clippy::unwrap_used)]

use pvla_test_support::zenoh_loopback as zenoh;
use std::time::Duration;

use criterion::Criterion;
use pvla_execution::{ExecutionError, World};
use pvla_interface::{
    ApplyReport, CameraModel, Command, CommandKind, DepthImage, EndEffectorDeltas, EpisodeSpec,
    Evaluation, Observation, RgbImage, RobotState, WorldDescription,
};
use pvla_remote::{BlockingTransport, RemoteWorld, serve_world};

const W: u32 = 640;
const H: u32 = 480;

/// A world that answers with one fixed 640x480 RGB-D frame.
struct Still {
    observation: Observation,
}

fn camera() -> CameraModel {
    CameraModel::pinhole(
        (W, H),
        [623.588, 623.588],
        [319.501, 239.545],
        (
            [0.0, -0.16, 0.36],
            [-0.09263245, 0.35892478, 0.23209205, 0.8992917],
        ),
    )
}

impl Still {
    fn new() -> Self {
        let n = (W * H) as usize;
        Still {
            observation: Observation {
                rgb: RgbImage {
                    width: W,
                    height: H,
                    data: (0..n * 3).map(|i| (i * 7 % 251) as u8).collect(),
                },
                depth: Some(DepthImage {
                    width: W,
                    height: H,
                    data: (0..n).map(|i| 0.5 + (i % 97) as f32 * 0.01).collect(),
                }),
                camera: camera(),
                robot: RobotState {
                    joint_names: (0..6).map(|i| format!("j{i}")).collect(),
                    positions: vec![0.0; 6],
                    end_effector: None,
                },
                instruction: "put the spoon on the towel".into(),
                fields: Default::default(),
            },
        }
    }
}

impl World for Still {
    fn describe(&self) -> WorldDescription {
        WorldDescription {
            name: "still".into(),
            version: "1".into(),
            tasks: vec!["still".into()],
            suites: Default::default(),
            commands: vec![CommandKind::EndEffectorDeltas],
            robot: "none".into(),
            joint_names: self.observation.robot.joint_names.clone(),
            control_hz: 5.0,
            camera: camera(),
            capabilities: vec![],
        }
    }
    fn reset(&mut self, _: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        Ok(self.observation.clone())
    }
    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        Ok(self.observation.clone())
    }
    fn apply(&mut self, _: &Command) -> Result<ApplyReport, ExecutionError> {
        Ok(ApplyReport {
            robot: self.observation.robot.clone(),
            time_s: 0.2,
            episode_over: false,
        })
    }
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        Ok(Evaluation {
            success: true,
            failure: None,
            facts: Default::default(),
            time_s: 0.0,
        })
    }
}

fn main() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server = BlockingTransport::open(&zenoh(vec![endpoint.clone()], vec![])).unwrap();
    let _served = serve_world(Box::new(Still::new()), &server, "pvla/world/bench").unwrap();
    let client = zenoh(vec![], vec![endpoint]);
    let mut world = None;
    for _ in 0..100 {
        match RemoteWorld::connect("pvla/world/bench", &client, Duration::from_secs(5)) {
            Ok(w) => {
                world = Some(w);
                break;
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    let mut world = world.expect("the served world never answered");
    let command = Command::EndEffectorDeltas(EndEffectorDeltas {
        rate_hz: 5.0,
        actions: vec![[0.01, 0.0, -0.01, 0.0, 0.0, 0.05, 1.0]; 4],
    });

    let mut c = Criterion::default().configure_from_args();
    let mut group = c.benchmark_group("remote_world_zenoh");
    group.throughput(criterion::Throughput::Bytes(u64::from(W * H) * 7));
    group.bench_function("observe_640x480_rgbd", |b| {
        b.iter(|| world.observe().unwrap())
    });
    group.throughput(criterion::Throughput::Elements(1));
    group.bench_function("apply_ee_deltas_x4", |b| {
        b.iter(|| world.apply(&command).unwrap())
    });
    group.finish();
    c.final_summary();
}
