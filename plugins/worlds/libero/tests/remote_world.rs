//! The LIBERO sidecar against the project's own client: `RemoteWorld` over
//! real Zenoh on loopback (multicast scouting off), every world call, the
//! refusals, and the geometry of an observation checked from the
//! observation alone (the table lifted from depth lands at the table's
//! height in the robot frame).
//!
//! Needs the venv `setup.sh` builds (about 2.2 GB), so it is ignored by
//! `cargo test`; `check.sh` runs it (`-- --ignored`). Run without the venv it
//! fails, naming `setup.sh`, rather than passing in silence.
#![allow(clippy::unwrap_used)]

use pvla_test_support::free_port;
use std::time::{Duration, Instant};

use glam::{DQuat, DVec3};
use pvla_execution::ExecutionError;
use pvla_execution::World;
use pvla_interface::{
    Command, CommandKind, EndEffectorDeltas, EpisodeSpec, FailureStage, GripperAction,
    GripperCommand, JointTrajectory, Observation,
};
use pvla_libero_world::{Settle, Sidecar, SidecarOptions, venv_python};
use pvla_remote::RemoteWorld;
use pvla_transport::{
    Backend, BlockingTransport, CommandMsg, ErrorKind, Header, Message, TransportConfig,
    ZenohConfig,
};

const KEY: &str = "pvla/world/libero";
/// Per call: a reset of a task whose env is not built yet takes up to 15 s
/// on 2 busy cores.
const TIMEOUT: Duration = Duration::from_secs(120);
const SIZE: u32 = 256;

fn settings(port: u16) -> TransportConfig {
    TransportConfig {
        kind: Backend::Zenoh,
        zenoh: ZenohConfig {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohConfig::default()
        },
        ..TransportConfig::default()
    }
}

fn timed<T>(what: &str, f: impl FnOnce() -> T) -> T {
    let started = Instant::now();
    let out = f();
    eprintln!("{what}: {:.3} s", started.elapsed().as_secs_f64());
    out
}

fn deltas(rows: Vec<[f64; 7]>) -> Command {
    Command::EndEffectorDeltas(EndEffectorDeltas {
        rate_hz: 20.0,
        actions: rows,
    })
}

/// Median robot-frame height of the points the bottom third of the image
/// lifts to, from the observation's own depth, K and T_r<-c.
fn table_height(o: &Observation) -> f64 {
    let c = &o.camera;
    let depth = o.depth.as_ref().unwrap();
    let q = c.robot_from_camera_rotation_xyzw;
    let rotation = DQuat::from_xyzw(q[0], q[1], q[2], q[3]);
    let translation = DVec3::from_array(c.robot_from_camera_translation);
    let mut z = Vec::new();
    let (w, h) = (depth.width as usize, depth.height as usize);
    for v in (2 * h / 3..h).step_by(4) {
        for u in (w / 4..3 * w / 4).step_by(4) {
            let d = f64::from(depth.data[v * w + u]);
            if d > 0.0 {
                let camera = DVec3::new(
                    (u as f64 - c.cx) / c.fx * d,
                    (v as f64 - c.cy) / c.fy * d,
                    d,
                );
                z.push((rotation * camera + translation).z);
            }
        }
    }
    assert!(!z.is_empty(), "no depth readings in the bottom third");
    z.sort_by(f64::total_cmp);
    z[z.len() / 2]
}

#[test]
#[ignore = "needs the LIBERO venv: plugins/worlds/libero/setup.sh, then plugins/worlds/libero/check.sh"]
fn libero_sidecar_serves_the_world_protocol() {
    let python = venv_python().unwrap_or_else(|e| panic!("{e}"));
    let port = free_port();
    let sidecar = timed("sidecar warm-up", || {
        Sidecar::start(&SidecarOptions {
            python,
            listen: format!("tcp/127.0.0.1:{port}"),
            key: KEY.into(),
            suites: vec!["libero_spatial".into(), "libero_object".into()],
            size: SIZE,
            ready_timeout: Duration::from_secs(300),
            settle: Settle::default(),
        })
        .unwrap()
    });
    eprintln!("{}", sidecar.ready_line());
    let mut world = RemoteWorld::connect(KEY, &settings(port), TIMEOUT).unwrap();

    // describe
    let d = world.describe();
    assert_eq!(d.name, "libero-world");
    assert_eq!(d.tasks.len(), 20, "{:?}", d.tasks);
    assert_eq!(d.tasks[0], "libero_spatial_00");
    assert_eq!(d.suites["libero_spatial_pick_place"].len(), 10);
    assert_eq!(d.suites["libero_object"].len(), 10);
    assert_eq!(
        d.commands,
        vec![CommandKind::EndEffectorDeltas, CommandKind::Gripper]
    );
    assert_eq!(d.control_hz, 20.0);
    assert_eq!(d.robot, "mounted_panda");
    assert_eq!(d.joint_names.len(), 7);
    // agentview: fovy 45 degrees, fy = (H / 2) / tan(22.5 degrees).
    let f = f64::from(SIZE) / 2.0 / (22.5f64.to_radians()).tan();
    assert!((d.camera.fx - f).abs() < 1e-6 && (d.camera.fy - f).abs() < 1e-6);
    assert_eq!(
        (d.camera.cx, d.camera.cy),
        ((f64::from(SIZE) - 1.0) / 2.0, (f64::from(SIZE) - 1.0) / 2.0)
    );

    // reset -> observation
    let spec = EpisodeSpec {
        task: "libero_spatial_00".into(),
        episode: 0,
        seed: None,
    };
    let o = timed("reset libero_spatial_00 #0 (env cached)", || {
        world.reset(&spec).unwrap()
    });
    o.rgb.validate().unwrap();
    assert_eq!((o.rgb.width, o.rgb.height), (SIZE, SIZE));
    let depth = o.depth.as_ref().unwrap();
    assert_eq!((depth.width, depth.height), (SIZE, SIZE));
    assert!(
        depth.data.iter().all(|d| d.is_finite() && *d >= 0.0),
        "depth in metres, 0 = no reading"
    );
    assert_eq!(
        o.instruction,
        "pick up the black bowl between the plate and the ramekin and place it on the plate"
    );
    assert_eq!(o.fields["source"], "the black bowl");
    assert_eq!(o.fields["goal"], "the plate");
    assert_eq!(o.fields["bddl_goal"], "(On akita_black_bowl_1 plate_1)");
    assert_eq!(
        o.camera, d.camera,
        "the description's camera is this scene's"
    );
    assert_eq!(o.robot.joint_names.len(), 9, "7 arm joints, 2 fingers");
    let tool = o.robot.end_effector.unwrap();
    // The Panda starts above the table, in front of its base.
    assert!(tool.position[0] > 0.2 && tool.position[2] > 0.1, "{tool:?}");
    // LIBERO's table top is 0.9 m above the floor, the robot base 0.912 m:
    // the depth image lifts the table to z = -0.012 m in the robot frame.
    let z = table_height(&o);
    assert!((z + 0.012).abs() < 0.02, "table lifted to z = {z:.4} m");
    eprintln!("table top lifted from depth: z = {z:.4} m (robot frame)");

    // observe: the same camera and robot, rendered again.
    let again = timed("observe", || world.observe().unwrap());
    assert_eq!(again.camera, o.camera);
    assert_eq!(again.robot, o.robot);

    // apply: a zero delta, then the gripper both ways.
    let report = timed("apply 1 zero end-effector delta", || {
        world
            .apply(&deltas(vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]))
            .unwrap()
    });
    assert!((report.time_s - 0.05).abs() < 1e-9, "{}", report.time_s);
    assert!(!report.episode_over);
    let moved = DVec3::from_array(report.robot.end_effector.unwrap().position)
        .distance(DVec3::from_array(tool.position));
    assert!(moved < 0.005, "a zero delta moved the tool {moved} m");
    let chunk = timed("apply 20 end-effector deltas (1 s)", || {
        world
            .apply(&deltas(vec![[0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0]; 20]))
            .unwrap()
    });
    // The world makes the tool follow the deltas' path (the OSC
    // controller alone would close about a quarter of each step): all of
    // it but the controller's lag of a few steps.
    let up = chunk.robot.end_effector.unwrap().position[2] - tool.position[2];
    assert!(
        (0.15..=0.21).contains(&up),
        "20 steps of +1 cm along z raised the tool {up} m, not about 0.2 m"
    );
    let closed = timed("apply gripper close", || {
        world
            .apply(&Command::Gripper(GripperCommand {
                action: GripperAction::Close,
                force_limit_n: Some(10.0),
                opening_m: None,
            }))
            .unwrap()
    });
    assert!(closed.time_s > chunk.time_s);
    let fingers = &closed.robot.positions[7..];
    assert!(
        fingers[0] < 0.005 && fingers[1] > -0.005,
        "closed on nothing: {fingers:?}"
    );
    // Open to a width: the fingers stop no narrower than asked, within the
    // 1 cm the finger target moves a control step.
    let half_open = world
        .apply(&Command::Gripper(GripperCommand {
            action: GripperAction::Open,
            force_limit_n: None,
            opening_m: Some(0.04),
        }))
        .unwrap();
    let apart = half_open.robot.positions[7] - half_open.robot.positions[8];
    assert!(
        (0.035..=0.055).contains(&apart),
        "opened to 4 cm, the fingers are {apart} m apart"
    );
    let open = world
        .apply(&Command::Gripper(GripperCommand {
            action: GripperAction::Open,
            force_limit_n: None,
            opening_m: None,
        }))
        .unwrap();
    let apart = open.robot.positions[7] - open.robot.positions[8];
    assert!(apart > 0.07, "fully open, the fingers are {apart} m apart");

    // evaluate: nothing done, not a success.
    let e = world.evaluate().unwrap();
    assert!(!e.success);
    assert_eq!(e.failure.as_ref().unwrap().stage, FailureStage::Grasp);
    assert!(!e.facts["goal_met"], "{e:?}");
    eprintln!("evaluation after reset: {e:?}");

    // Refusals. A NaN command: the client refuses it before it leaves...
    world.reset(&spec).unwrap();
    let nan = deltas(vec![[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0]]);
    match world.apply(&nan) {
        Err(ExecutionError::InvalidRequest(m)) => assert!(m.contains("NaN"), "{m}"),
        other => panic!("a NaN delta was not refused by the client: {other:?}"),
    }
    // ... and the sidecar refuses it on arrival too.
    let transport = BlockingTransport::open(&settings(port)).unwrap();
    let reply = transport
        .request(
            &format!("{KEY}/apply"),
            &Message::Command(CommandMsg {
                header: Header::now("base_link"),
                command: nan,
            }),
            TIMEOUT,
        )
        .unwrap();
    match reply {
        Message::Error(e) => {
            assert_eq!(e.kind, ErrorKind::InvalidRequest);
            assert!(e.message.to_lowercase().contains("nan"), "{}", e.message);
        }
        other => panic!("the sidecar applied a NaN delta: {other:?}"),
    }
    // A step past the controller's range, a command kind it does not take,
    // an init state past the 50, a task it does not have.
    let refused = |r: Result<(), ExecutionError>, want: &str| match r {
        Err(ExecutionError::Remote { message, .. }) => {
            assert!(message.starts_with("invalid_request: "), "{message}");
            assert!(message.contains(want), "{message}");
        }
        other => panic!("expected a refusal naming {want:?}, got {other:?}"),
    };
    refused(
        world
            .apply(&deltas(vec![[0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]))
            .map(|_| ()),
        "0.05 m",
    );
    refused(
        world
            .apply(&Command::JointTrajectory(JointTrajectory {
                joint_names: d.joint_names.clone(),
                dt: 0.1,
                positions: vec![o.robot.positions[..7].to_vec()],
            }))
            .map(|_| ()),
        "not joint_trajectory",
    );
    refused(
        world
            .reset(&EpisodeSpec {
                episode: 50,
                ..spec.clone()
            })
            .map(|_| ()),
        "0..49",
    );
    refused(
        world
            .reset(&EpisodeSpec {
                task: "libero_spatial_10".into(),
                ..spec.clone()
            })
            .map(|_| ()),
        "no task `libero_spatial_10`",
    );
    // A valid command still goes through after the refusals.
    world.apply(&deltas(vec![[0.0; 7]])).unwrap();

    // The simulator's boxes; no grasp hint.
    let boxes = world.collision_boxes().unwrap();
    let names: Vec<&str> = boxes.iter().map(|b| b.name.as_str()).collect();
    for want in ["akita_black_bowl_1", "plate_1", "table"] {
        assert!(names.contains(&want), "{names:?}");
    }
    match world.grasp_hint([0.5, 0.0, 0.0]) {
        Err(ExecutionError::NotOffered { what, .. }) => assert_eq!(what, "grasp_hint"),
        other => panic!("grasp_hint: {other:?}"),
    }

    // Another suite's scene: its env is built on first use, and its camera
    // (LIBERO-Object's floor scene) is not the description's.
    let object = EpisodeSpec {
        task: "libero_object_00".into(),
        episode: 1,
        seed: None,
    };
    let o2 = timed("reset libero_object_00 #1 (env built)", || {
        world.reset(&object).unwrap()
    });
    assert_eq!(o2.fields["goal"], "the basket");
    eprintln!(
        "libero_object camera at {:?} (libero_spatial's at {:?})",
        o2.camera.robot_from_camera_translation, o.camera.robot_from_camera_translation
    );
    timed("reset libero_object_00 #2 (env cached)", || {
        world
            .reset(&EpisodeSpec {
                episode: 2,
                ..object.clone()
            })
            .unwrap()
    });
    assert!(!world.evaluate().unwrap().success);
    drop(sidecar);
}
