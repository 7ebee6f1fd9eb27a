//! Remote worlds and executors over Zenoh on loopback (peer mode, multicast
//! scouting off, explicit `tcp/127.0.0.1` endpoints), and over LCM `memq://`
//! with feature `lcm` of pvla-transport: what a remote call gives is exactly
//! what the in-process call gives; a stopped server is `Unreachable` within
//! the timeout and a restarted one answers the next call.
#![allow(clippy::unwrap_used)]

use pvla_test_support::{free_port, zenoh_loopback as zenoh};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use pvla_execution::{ExecutionError, Executor, World};
use pvla_interface::{
    ApplyReport, CameraModel, CollisionWorld, Command, CommandKind, DepthImage, EndEffectorDeltas,
    EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep, ExecutionTimings, ExecutorDescription,
    ExecutorKind, Failure, FailureStage, GripperAction, GripperCommand, Observation, Pose,
    RgbImage, RobotState, SceneBox, WorldDescription,
};
use pvla_remote::{
    BlockingTransport, RemoteExecutor, RemoteWorld, TransportConfig, serve_executor, serve_world,
    unreachable_failure,
};

/// A point mass moved by end-effector deltas: deterministic, with an image
/// whose bytes depend on its position.
struct PointMass {
    position: [f64; 3],
    time_s: f64,
    steps: u32,
    episode: u32,
}

const GOAL: [f64; 3] = [0.3, 0.0, 0.1];
const MAX_STEPS: u32 = 20;

impl PointMass {
    fn new() -> Self {
        PointMass {
            position: [0.0; 3],
            time_s: 0.0,
            steps: 0,
            episode: 0,
        }
    }

    fn robot(&self) -> RobotState {
        RobotState {
            joint_names: vec!["x".into(), "y".into(), "z".into()],
            positions: self.position.to_vec(),
            end_effector: Some(Pose {
                position: self.position,
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            }),
        }
    }

    fn camera() -> CameraModel {
        CameraModel::pinhole(
            (32, 24),
            [30.0, 30.0],
            [16.0, 12.0],
            ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),
        )
    }

    fn observation(&self) -> Observation {
        let (w, h) = (32u32, 24u32);
        let seed = (self.position[0] * 1000.0) as i64 + 7 * self.episode as i64;
        let mut fields = BTreeMap::new();
        fields.insert("source".to_string(), "the mass".to_string());
        Observation {
            rgb: RgbImage {
                width: w,
                height: h,
                data: (0..w * h * 3)
                    .map(|i| (i as i64 * 31 + seed).rem_euclid(251) as u8)
                    .collect(),
            },
            depth: Some(DepthImage {
                width: w,
                height: h,
                data: (0..w * h)
                    .map(|i| 0.5 + i as f32 * 1e-3 + self.position[2] as f32)
                    .collect(),
            }),
            camera: Self::camera(),
            robot: self.robot(),
            instruction: "move the mass to the goal".into(),
            fields,
        }
    }
}

impl World for PointMass {
    fn describe(&self) -> WorldDescription {
        WorldDescription {
            name: "point-mass".into(),
            version: "1".into(),
            tasks: vec!["reach".into()],
            suites: Default::default(),
            commands: vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper],
            robot: "point".into(),
            joint_names: vec!["x".into(), "y".into(), "z".into()],
            control_hz: 5.0,
            camera: Self::camera(),
            capabilities: vec!["collision_boxes".into()],
        }
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        if episode.task != "reach" {
            return Err(ExecutionError::InvalidRequest(format!(
                "unknown task `{}`",
                episode.task
            )));
        }
        *self = PointMass::new();
        self.episode = episode.episode;
        Ok(self.observation())
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        Ok(self.observation())
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        match command {
            Command::EndEffectorDeltas(d) => {
                for a in &d.actions {
                    if self.steps >= MAX_STEPS {
                        break;
                    }
                    for (p, d) in self.position.iter_mut().zip(a) {
                        *p += d;
                    }
                    self.time_s += 1.0 / d.rate_hz;
                    self.steps += 1;
                }
            }
            Command::Gripper(_) => self.time_s += 0.5,
            other => {
                return Err(ExecutionError::InvalidRequest(format!(
                    "point-mass does not accept {}",
                    other.kind()
                )));
            }
        }
        Ok(ApplyReport {
            robot: self.robot(),
            time_s: self.time_s,
            episode_over: self.steps >= MAX_STEPS,
        })
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        let d: f64 = (0..3)
            .map(|k| (self.position[k] - GOAL[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        let success = d < 0.01;
        let mut facts = BTreeMap::new();
        facts.insert("moved".to_string(), self.steps > 0);
        facts.insert("on_target".to_string(), success);
        Ok(Evaluation {
            success,
            failure: (!success).then(|| Failure {
                stage: FailureStage::Place,
                reason: format!("{d:.3} m from the goal"),
            }),
            facts,
            time_s: self.time_s,
        })
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        Ok(vec![SceneBox {
            name: "table".into(),
            center: [0.3, 0.0, -0.01],
            half_extents: [0.5, 0.5, 0.01],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }])
    }
}

/// A policy-like executor: heads to the first target in steps of at most
/// 5 cm, done when there.
struct Stepper;

impl Executor for Stepper {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: "stepper".into(),
            version: "1".into(),
            kind: ExecutorKind::Policy,
            slots: vec![],
            commands: vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper],
            observe_every_step: false,
            capabilities: vec![],
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let Some(target) = request.targets.first() else {
            return Ok(ExecuteStep {
                commands: vec![],
                done: true,
                failure: Some(Failure {
                    stage: FailureStage::Planning,
                    reason: "no target".into(),
                }),
                timings: ExecutionTimings::default(),
                plans: Vec::new(),
                observe_next: false,
            });
        };
        let at = &request.robot.positions;
        let delta: Vec<f64> = (0..3)
            .map(|k| (target.position[k] - at[k]).clamp(-0.05, 0.05))
            .collect();
        let done = delta.iter().all(|d| d.abs() < 1e-9);
        let commands = if done {
            vec![Command::Gripper(GripperCommand {
                action: GripperAction::Open,
                force_limit_n: None,
                opening_m: None,
            })]
        } else {
            vec![Command::EndEffectorDeltas(EndEffectorDeltas {
                rate_hz: 5.0,
                actions: vec![[delta[0], delta[1], delta[2], 0.0, 0.0, 0.0, 1.0]],
            })]
        };
        Ok(ExecuteStep {
            commands,
            done,
            failure: None,
            timings: ExecutionTimings {
                planning_s: 0.001,
                execution_s: 0.0,
            },
            plans: Vec::new(),
            observe_next: false,
        })
    }
}

/// A serving and a calling Zenoh peer on loopback.
fn zenoh_pair() -> (BlockingTransport, TransportConfig) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let server = BlockingTransport::open(&zenoh(vec![endpoint.clone()], vec![])).unwrap();
    (server, zenoh(vec![], vec![endpoint]))
}

/// Retries `connect` until the peers have found each other.
fn eventually<T>(mut connect: impl FnMut() -> Result<T, ExecutionError>) -> T {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match connect() {
            Ok(v) => return v,
            Err(e) if Instant::now() < deadline => {
                eprintln!("not yet: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("never connected: {e}"),
        }
    }
}

fn episode() -> EpisodeSpec {
    EpisodeSpec {
        task: "reach".into(),
        episode: 3,
        seed: Some(u64::MAX - 5),
    }
}

fn commands() -> Vec<Command> {
    vec![
        Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![
                [0.1, 0.0, 0.05, 0.0, 0.0, 0.1, 1.0],
                [0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.5],
            ],
        }),
        Command::Gripper(GripperCommand {
            action: GripperAction::Close,
            force_limit_n: Some(4.0),
            opening_m: None,
        }),
        Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]],
        }),
    ]
}

/// Drives `remote` and an in-process twin through the same episode and
/// requires identical answers.
fn same_as_in_process(remote: &mut dyn World) {
    let mut local = PointMass::new();
    assert_eq!(remote.describe(), local.describe());
    assert_eq!(
        remote.reset(&episode()).unwrap(),
        local.reset(&episode()).unwrap()
    );
    for command in commands() {
        assert_eq!(
            remote.apply(&command).unwrap(),
            local.apply(&command).unwrap()
        );
        assert_eq!(remote.observe().unwrap(), local.observe().unwrap());
    }
    assert_eq!(remote.evaluate().unwrap(), local.evaluate().unwrap());
    assert_eq!(
        remote.collision_boxes().unwrap(),
        local.collision_boxes().unwrap()
    );
}

#[test]
fn a_remote_world_over_zenoh_answers_what_the_world_answers() {
    let (server, client) = zenoh_pair();
    let served = serve_world(Box::new(PointMass::new()), &server, "pvla/world/mass").unwrap();
    let mut remote =
        eventually(|| RemoteWorld::connect("pvla/world/mass", &client, Duration::from_secs(2)));
    same_as_in_process(&mut remote);

    // Refusals come back typed: an aid the world lacks is `NotOffered`, a
    // refused command the world's own text.
    let err = remote.grasp_hint([0.3, 0.0, 0.0]).unwrap_err();
    assert!(
        matches!(
            err,
            ExecutionError::NotOffered {
                what: "grasp_hint",
                ..
            }
        ),
        "{err}"
    );
    let err = remote
        .apply(&Command::JointVelocities(pvla_interface::JointVelocities {
            rate_hz: 10.0,
            joint_names: vec!["x".into()],
            velocities: vec![vec![0.1]],
            gripper: vec![1.0],
        }))
        .unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Remote { message, .. }
            if message.contains("invalid_request") && message.contains("does not accept joint_velocities")),
        "{err}"
    );
    let err = remote
        .reset(&EpisodeSpec {
            task: "fly".into(),
            episode: 0,
            seed: None,
        })
        .unwrap_err();
    assert!(err.to_string().contains("unknown task `fly`"), "{err}");
    // A malformed command is refused before it leaves.
    let err = remote
        .apply(&Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 0.0,
            actions: vec![],
        }))
        .unwrap_err();
    assert!(matches!(err, ExecutionError::InvalidRequest(_)), "{err}");
    served.stop();
}

#[test]
fn a_remote_executor_over_zenoh_runs_a_multi_step_episode() {
    let (server, client) = zenoh_pair();
    let _served = serve_executor(Box::new(Stepper), &server, "pvla/executor/stepper").unwrap();
    let mut executor = eventually(|| {
        RemoteExecutor::open("pvla/executor/stepper", &client, Duration::from_secs(2))
    });
    assert_eq!(executor.describe(), Stepper.describe());
    let mut world = PointMass::new();
    executor.reset(&episode()).unwrap();
    let first = world.reset(&episode()).unwrap();
    let target =
        pvla_interface::SlotTarget::point("place", "pointing", [0.12, -0.04, 0.0], [0.5, 0.5]);
    let mut request = ExecuteRequest {
        step: 0,
        targets: vec![target],
        robot: first.robot.clone(),
        observation: Some(first),
        collision: CollisionWorld::empty(),
    };
    let mut steps = 0;
    loop {
        let step = executor.execute(&request).unwrap();
        assert_eq!(step, Stepper.execute(&request).unwrap());
        let mut robot = request.robot.clone();
        for c in &step.commands {
            robot = world.apply(c).unwrap().robot;
        }
        steps += 1;
        if step.done {
            break;
        }
        assert!(steps < 20, "never done");
        request.step += 1;
        request.robot = robot;
        request.observation = None;
    }
    assert_eq!(steps, 4, "3 moves of at most 5 cm, then done");
    let at = world.observe().unwrap().robot.positions;
    assert!(
        (at[0] - 0.12).abs() < 1e-9 && (at[1] + 0.04).abs() < 1e-9,
        "{at:?}"
    );
}

/// A planner that asks for an observation after its second call only, and
/// reports per call (as a plan) whether its request carried one.
struct Looker;

impl Executor for Looker {
    fn describe(&self) -> ExecutorDescription {
        ExecutorDescription {
            name: "looker".into(),
            kind: ExecutorKind::Planner,
            ..Stepper.describe()
        }
    }

    fn reset(&mut self, _episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        Ok(())
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let seen = if request.observation.is_some() {
            "observed"
        } else {
            "blind"
        };
        Ok(ExecuteStep {
            commands: vec![Command::EndEffectorDeltas(EndEffectorDeltas {
                rate_hz: 5.0,
                actions: vec![[0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]],
            })],
            done: request.step == 3,
            failure: None,
            timings: ExecutionTimings::default(),
            plans: vec![pvla_interface::SegmentPlan {
                segment: format!("step {}", request.step),
                status: seen.into(),
                solve_time_s: 0.0,
            }],
            observe_next: request.step == 1,
        })
    }
}

#[test]
fn an_answer_that_asks_gets_an_observation_with_the_next_call_over_zenoh() {
    let (server, client) = zenoh_pair();
    let _served = serve_executor(Box::new(Looker), &server, "pvla/executor/looker").unwrap();
    let mut executor = eventually(|| {
        RemoteExecutor::open("pvla/executor/looker", &client, Duration::from_secs(2))
    });
    let mut world = PointMass::new();
    let first = world.reset(&episode()).unwrap();
    let report = pvla_execution::drive(
        &mut world,
        &mut executor,
        &episode(),
        Vec::new(),
        &first,
        CollisionWorld::empty(),
        pvla_execution::DriveLimits::default(),
    )
    .unwrap();
    let seen: Vec<&str> = report.plans.iter().map(|p| p.status.as_str()).collect();
    assert_eq!(seen, ["observed", "blind", "observed", "blind"]);
}

#[test]
fn a_stopped_server_is_unreachable_and_a_restarted_one_answers() {
    let (server, client) = zenoh_pair();
    let timeout = Duration::from_millis(800);
    let served = serve_world(Box::new(PointMass::new()), &server, "pvla/world/flaky").unwrap();
    let mut remote = eventually(|| RemoteWorld::connect("pvla/world/flaky", &client, timeout));
    remote.reset(&episode()).unwrap();
    remote.apply(&commands()[0]).unwrap();

    served.stop();
    let started = Instant::now();
    let err = remote.apply(&commands()[0]).unwrap_err();
    let waited = started.elapsed();
    assert!(matches!(err, ExecutionError::Unreachable { .. }), "{err}");
    // Not a timing claim: the call must give up rather than hang forever.
    assert!(waited < Duration::from_secs(60), "{waited:?}");
    let failure = unreachable_failure(&err).unwrap();
    assert_eq!(failure.stage, FailureStage::Other);
    assert!(
        failure.reason.starts_with("world unreachable: "),
        "{failure:?}"
    );

    // A new server (a restarted process) answers the very next call.
    let _again = serve_world(Box::new(PointMass::new()), &server, "pvla/world/flaky").unwrap();
    let observation = eventually(|| remote.reset(&episode()));
    assert_eq!(observation, PointMass::new().reset(&episode()).unwrap());
}

/// A world whose `observe` blocks until the test lets it go, so the client's
/// timeout fires whatever the machine's speed.
struct Hung(PointMass, Arc<(std::sync::Mutex<bool>, std::sync::Condvar)>);

impl World for Hung {
    fn describe(&self) -> WorldDescription {
        self.0.describe()
    }
    fn reset(&mut self, e: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        self.0.reset(e)
    }
    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        let (released, wake) = &*self.1;
        let mut released = released.lock().unwrap();
        while !*released {
            released = wake.wait(released).unwrap();
        }
        self.0.observe()
    }
    fn apply(&mut self, c: &Command) -> Result<ApplyReport, ExecutionError> {
        self.0.apply(c)
    }
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        panic!("evaluate exploded")
    }
}

#[test]
fn a_hung_server_is_told_from_a_dead_one_and_a_panic_is_an_error() {
    let (server, client) = zenoh_pair();
    let timeout = Duration::from_millis(500);
    let gate = Arc::new((std::sync::Mutex::new(false), std::sync::Condvar::new()));
    let _served = serve_world(
        Box::new(Hung(PointMass::new(), gate.clone())),
        &server,
        "pvla/world/hung",
    )
    .unwrap();
    let mut remote = eventually(|| RemoteWorld::connect("pvla/world/hung", &client, timeout));
    let err = remote.observe().unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Unreachable { message, .. } if message.contains("hung")),
        "{err}"
    );
    *gate.0.lock().unwrap() = true;
    gate.1.notify_all();

    // A panic is answered as an internal error, however long unwinding and a
    // backtrace take, so this client waits as long as it needs to.
    let mut patient =
        RemoteWorld::connect("pvla/world/hung", &client, Duration::from_secs(60)).unwrap();
    let err = patient.evaluate().unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Remote { message, .. }
            if message.contains("internal") && message.contains("evaluate exploded")),
        "{err}"
    );
    // The server goes on after a panic.
    patient.reset(&episode()).unwrap();

    let err = RemoteWorld::connect("pvla/world/nobody", &client, timeout).unwrap_err();
    assert!(
        matches!(&err, ExecutionError::Unreachable { message, .. } if !message.contains("hung")),
        "{err}"
    );
}

#[cfg(feature = "lcm")]
#[test]
fn a_remote_world_over_lcm_memq_answers_what_the_world_answers() {
    let settings = TransportConfig {
        kind: pvla_transport::Backend::Lcm,
        lcm: pvla_transport::LcmConfig {
            url: "memq://".into(),
        },
        ..TransportConfig::default()
    };
    let transport = Arc::new(BlockingTransport::open(&settings).unwrap());
    let _served = serve_world(Box::new(PointMass::new()), &transport, "pvla/world/lcm").unwrap();
    let mut remote =
        RemoteWorld::over(transport.clone(), "pvla/world/lcm", Duration::from_secs(2)).unwrap();
    same_as_in_process(&mut remote);
}
