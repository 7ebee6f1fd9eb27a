//! The cuRobo bridge against a real Python sidecar over real Zenoh on
//! loopback (multicast scouting off), planning with the numpy planner
//! double: the exported robot files, the whole planner protocol with its
//! statuses, pick-and-place episodes of the `curobo-planner` executor on
//! the WidowX world, and a sidecar killed mid-run.
//!
//! Mandatory under CI=true; elsewhere skipped, loudly, when python3 or the
//! sidecar's packages are missing.
#![allow(clippy::unwrap_used)]

mod oracle;

use pvla_test_support::free_port;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use glam::DVec3;
use pvla_curobo_bridge::{PIP_INSTALL, Sidecar, SidecarOptions, python_ready};
use pvla_interface::{EpisodeSpec, FailureStage, SceneBox};
use pvla_motion::{RobotDescription, RobotModel};
use pvla_motion_planner::planner::{
    GoalOrientation, InProcessPlanner, JointState, PathKind, PlanJointRequest, PlanPoseRequest,
    PlanResult, Planner, SetWorldRequest, ToolGoal, status,
};
use pvla_motion_planner::remote::{RemotePlanner, curobo_planner};
use pvla_motion_planner::{MotionPlanner, PlannerError};
use pvla_transport::ZenohConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

const TIMEOUT: Duration = Duration::from_secs(30);

/// Whether the sidecar can run; under CI=true its absence fails the test.
fn ready(test: &str) -> bool {
    pvla_test_support::require(
        &format!(
            "the cuRobo sidecar's Python packages for {test} (python3 with zenoh, msgpack, \
             numpy, yaml: {PIP_INSTALL})"
        ),
        python_ready(),
    )
}

/// The exported robot files in a fresh directory; the cuRobo config's path.
fn export(dir: &Path) -> PathBuf {
    let d = RobotDescription::wx250s();
    std::fs::write(
        dir.join("wx250s.urdf"),
        pvla_motion::export::urdf(&d).unwrap(),
    )
    .unwrap();
    let config = dir.join("wx250s.yml");
    std::fs::write(
        &config,
        pvla_motion::export::curobo_config(&d, "wx250s.urdf").unwrap(),
    )
    .unwrap();
    config
}

fn sidecar(robot: &Path, port: u16, key: &str) -> Sidecar {
    Sidecar::start(&SidecarOptions {
        robot: robot.to_path_buf(),
        listen: format!("tcp/127.0.0.1:{port}"),
        key: key.into(),
        backend: "double".into(),
        python: "python3".into(),
        ready_timeout: TIMEOUT,
    })
    .unwrap()
}

fn client(port: u16, key: &str) -> RemotePlanner {
    let settings = ZenohConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohConfig::default()
    };
    RemotePlanner::connect(&settings, key, TIMEOUT, TIMEOUT).unwrap()
}

#[test]
fn the_exported_files_give_pvla_motions_forward_kinematics() {
    if !ready("the_exported_files_give_pvla_motions_forward_kinematics") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = export(dir.path());
    let model = RobotModel::wx250s();
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let qs: Vec<Vec<f64>> = (0..200)
        .map(|_| model.random_configuration(&mut rng))
        .collect();
    let script = pvla_curobo_bridge::sidecar_script().with_file_name("robot.py");
    let mut child = Command::new("python3")
        .arg(script)
        .arg(&config)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(serde_json::to_string(&qs).unwrap().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "robot.py failed");
    let theirs: Vec<[f64; 3]> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(theirs.len(), 200);
    let worst = qs
        .iter()
        .zip(&theirs)
        .map(|(q, p)| {
            (model.end_effector_pose(q).unwrap().position - DVec3::from_array(*p)).length()
        })
        .fold(0.0, f64::max);
    println!("largest FK disagreement over 200 joint states: {worst:.2e} m");
    assert!(worst < 1e-4, "largest FK disagreement {worst} m");
}

fn table() -> SceneBox {
    SceneBox {
        name: "table".into(),
        center: [0.3, 0.0, -0.02],
        half_extents: [0.4, 0.5, 0.02],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    }
}

/// A start above the table with the tool pointing down.
const START: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];

fn state(q: &[f64]) -> JointState {
    JointState {
        joint_names: RobotModel::wx250s().joint_names(),
        positions: q.to_vec(),
    }
}

fn pose_request(start: &[f64], position: [f64; 3], path: PathKind) -> PlanPoseRequest {
    PlanPoseRequest {
        start: state(start),
        goal: ToolGoal {
            position,
            orientation: GoalOrientation::TopDown { yaw: Some(0.3) },
        },
        path,
        velocity_scale: 0.5,
        cartesian_speed: 0.1,
    }
}

/// Every status the pick-and-place can meet, asked of `planner`.
fn statuses(planner: &mut dyn Planner) -> Vec<(String, PlanResult)> {
    let mut out = Vec::new();
    let free = pose_request(&START, [0.3, 0.1, 0.12], PathKind::FreeSpace);
    out.push(("before set_world".into(), planner.plan_pose(&free).unwrap()));
    planner
        .set_world(&SetWorldRequest {
            cuboids: vec![table()],
        })
        .unwrap();
    out.push(("free space".into(), planner.plan_pose(&free).unwrap()));
    let far = pose_request(&START, [1.5, 0.0, 0.2], PathKind::FreeSpace);
    out.push(("out of reach".into(), planner.plan_pose(&far).unwrap()));
    let mut limits = START;
    limits[1] = 2.5;
    let bad_start = pose_request(&limits, [0.3, 0.1, 0.12], PathKind::FreeSpace);
    out.push((
        "start out of limits".into(),
        planner.plan_pose(&bad_start).unwrap(),
    ));
    let q = planner.plan_pose(&free).unwrap();
    let above = q.trajectory.unwrap().positions.last().unwrap().clone();
    let down = pose_request(&above, [0.3, 0.1, 0.02], PathKind::StraightLine);
    out.push(("straight line".into(), planner.plan_pose(&down).unwrap()));
    let joint = PlanJointRequest {
        start: state(&START),
        goal: state(&above),
        velocity_scale: 0.5,
    };
    out.push(("joint space".into(), planner.plan_joint(&joint).unwrap()));
    // A box around the arm at the start: the start collides.
    planner
        .set_world(&SetWorldRequest {
            cuboids: vec![
                table(),
                SceneBox {
                    name: "around the wrist".into(),
                    center: RobotModel::wx250s()
                        .end_effector_pose(&START)
                        .unwrap()
                        .position
                        .to_array(),
                    half_extents: [0.05, 0.05, 0.05],
                    orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                },
            ],
        })
        .unwrap();
    out.push((
        "start in collision".into(),
        planner.plan_pose(&free).unwrap(),
    ));
    out
}

fn expected() -> Vec<(&'static str, &'static str)> {
    vec![
        ("before set_world", status::INVALID_QUERY),
        ("free space", status::SUCCESS),
        ("out of reach", status::IK_FAIL),
        ("start out of limits", status::START_OUT_OF_LIMITS),
        ("straight line", status::SUCCESS),
        ("joint space", status::SUCCESS),
        ("start in collision", status::START_COLLIDING),
    ]
}

#[test]
fn statuses_pass_through_the_protocol_as_in_process() {
    if !ready("statuses_pass_through_the_protocol_as_in_process") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let robot = export(dir.path());
    let port = free_port();
    let key = "pvla/planner/statuses";
    let side = sidecar(&robot, port, key);
    assert!(
        side.ready_line().contains("planner double"),
        "{}",
        side.ready_line()
    );
    let mut remote = client(port, key);
    let description = remote.describe().unwrap();
    assert_eq!(description.joint_names, RobotModel::wx250s().joint_names());
    assert_eq!(description.tool_frame, "ee_gripper_link");
    let mut local = InProcessPlanner::new(RobotModel::wx250s());
    let want = expected();
    for (who, got) in [
        ("sidecar", statuses(&mut remote)),
        ("in process", statuses(&mut local)),
    ] {
        let got: Vec<(String, String)> = got.into_iter().map(|(c, r)| (c, r.status)).collect();
        let want: Vec<(String, String)> = want
            .iter()
            .map(|(c, s)| (c.to_string(), s.to_string()))
            .collect();
        assert_eq!(got, want, "{who}");
    }

    // A successful plan's trajectory starts at the start, ends at the goal
    // and is collision free in pvla-motion's own model.
    remote
        .set_world(&SetWorldRequest {
            cuboids: vec![table()],
        })
        .unwrap();
    let plan = remote
        .plan_pose(&pose_request(&START, [0.3, 0.1, 0.12], PathKind::FreeSpace))
        .unwrap();
    let t = plan.trajectory.unwrap();
    assert!((t.dt - 0.02).abs() < 1e-12 && plan.solve_time_s > 0.0);
    let model = RobotModel::wx250s();
    for (a, b) in t.positions[0].iter().zip(&START) {
        assert!((a - b).abs() < 1e-9);
    }
    let end = model
        .end_effector_pose(t.positions.last().unwrap())
        .unwrap();
    assert!((end.position - DVec3::new(0.3, 0.1, 0.12)).length() < 2e-3);
    // Tool x-axis down, at yaw 0.3: Rz(0.3) Ry(pi/2) takes z to (cos, sin, 0).
    let z = end.orientation * DVec3::Z;
    assert!(
        (z - DVec3::new(0.3f64.cos(), 0.3f64.sin(), 0.0)).length() < 2e-2,
        "{z}"
    );
    let table_box = pvla_motion::OrientedBox::try_from(&table()).unwrap();
    for q in &t.positions {
        assert!(
            model
                .min_obstacle_distance(q, std::slice::from_ref(&table_box))
                .unwrap()
                >= 0.0
        );
    }

    // Malformed input is an error naming it, not a status.
    let mut wrong = pose_request(&START, [0.3, 0.1, 0.12], PathKind::FreeSpace);
    wrong.start.joint_names[0] = "hip".into();
    let e = remote.plan_pose(&wrong).unwrap_err();
    assert!(
        matches!(&e, PlannerError::InvalidRequest { message, .. } if message.contains("hip")),
        "{e}"
    );
    let bad_box = SceneBox {
        half_extents: [0.1, -0.1, 0.1],
        ..table()
    };
    let e = remote
        .set_world(&SetWorldRequest {
            cuboids: vec![bad_box],
        })
        .unwrap_err();
    assert!(e.to_string().contains("half_extents"), "{e}");
}

fn curobo_executor(port: u16, key: &str) -> MotionPlanner {
    curobo_planner(&json!({
        "key": key,
        "connect": [format!("tcp/127.0.0.1:{port}")],
        "timeout_ms": 20_000,
    }))
    .unwrap()
}

fn spec(task: &str, episode: u32) -> EpisodeSpec {
    EpisodeSpec {
        task: task.into(),
        episode,
        seed: None,
    }
}

#[test]
fn the_curobo_planner_executor_picks_and_places_on_the_widowx_world() {
    if !ready("the_curobo_planner_executor_picks_and_places_on_the_widowx_world") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let robot = export(dir.path());
    let port = free_port();
    let key = "pvla/planner/episodes";
    let _side = sidecar(&robot, port, key);
    let specs = [spec("carrot_on_plate", 0), spec("spoon_on_towel", 0)];
    let (pipeline, targets) = (oracle::main_pipeline(), oracle::targets(&specs));
    let mut runner = oracle::runner(&pipeline, &targets, Box::new(curobo_executor(port, key)));
    let mut successes = 0;
    for spec in &specs {
        let run = runner.run(&oracle::planned(spec)).unwrap();
        let (task, record) = (&spec.task, &run.record);
        // Every planned segment went through the sidecar.
        let plans = &record.plans;
        assert!(!plans.is_empty(), "{task}: nothing planned");
        assert!(
            plans.iter().all(|p| p.status == status::SUCCESS)
                == record
                    .failure
                    .as_ref()
                    .is_none_or(|f| f.stage != FailureStage::Planning),
            "{task}: {plans:?} vs {:?}",
            record.failure
        );
        println!(
            "{task}: success {}, failure {:?}, segments {:?}",
            record.success,
            record.failure,
            plans
                .iter()
                .map(|p| format!("{} {} {:.3} s", p.segment, p.status, p.solve_time_s))
                .collect::<Vec<_>>()
        );
        assert!(run.robot_states.len() > 1, "{task}: the arm never moved");
        successes += usize::from(record.success);
    }
    assert!(
        successes >= 1,
        "no episode through the planner double succeeded"
    );
}

#[test]
fn a_killed_sidecar_fails_the_episode_as_planning_and_the_run_goes_on() {
    if !ready("a_killed_sidecar_fails_the_episode_as_planning_and_the_run_goes_on") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let robot = export(dir.path());
    let port = free_port();
    let key = "pvla/planner/restart";
    let side = sidecar(&robot, port, key);
    let task = "carrot_on_plate";
    let specs: Vec<EpisodeSpec> = (0..24).map(|e| spec(task, e)).collect();
    let (pipeline, targets) = (oracle::main_pipeline(), oracle::targets(&specs));
    let mut runner = oracle::runner(&pipeline, &targets, Box::new(curobo_executor(port, key)));
    let first = runner.run(&oracle::planned(&specs[0])).unwrap();
    assert!(!first.record.plans.is_empty());

    side.kill();
    let failed = runner.run(&oracle::planned(&specs[1])).unwrap().record;
    let failure = failed.failure.expect("no planner, no success");
    assert_eq!(failure.stage, FailureStage::Planning, "{failure:?}");
    assert!(
        failure
            .reason
            .starts_with("approach: planner unreachable: `pvla/planner/restart/"),
        "{failure:?}"
    );
    assert_eq!(failed.plans[0].status, "planner unreachable");

    // Back on the same endpoint: the executor's session reconnects and
    // the next episode is planned again.
    let _back = sidecar(&robot, port, key);
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut episode = 2;
    loop {
        let record = runner
            .run(&oracle::planned(&specs[episode]))
            .unwrap()
            .record;
        let unreachable = record
            .failure
            .as_ref()
            .is_some_and(|f| f.reason.contains("planner unreachable"));
        if !unreachable {
            assert!(record.plans.iter().any(|p| p.status == status::SUCCESS));
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the sidecar came back but was not used within 30 s"
        );
        episode = (episode + 1) % 24;
        std::thread::sleep(Duration::from_millis(500));
    }
}

#[test]
fn bad_curobo_planner_configs_are_refused_naming_the_key() {
    let refused = |config: serde_json::Value| match curobo_planner(&config) {
        Ok(_) => panic!("{config} was accepted"),
        Err(e) => e.to_string(),
    };
    let e = refused(json!({"key": "pvla/executor/curobo"}));
    assert!(
        e.contains("pvla/planner/<name>") && e.contains("pvla/executor/curobo"),
        "{e}"
    );
    let e = refused(json!({"conect": ["tcp/127.0.0.1:7460"]}));
    assert!(
        e.contains("unknown key `conect`") && e.contains("connect"),
        "{e}"
    );
    let e = refused(json!({"timeout_ms": -5}));
    assert!(e.contains("`timeout_ms`") && e.contains("-5"), "{e}");
    let e = refused(json!({"connect": "tcp/127.0.0.1:7460"}));
    assert!(e.contains("`connect` must be a list"), "{e}");
    let e = refused(json!({"lift_height_m": 0}));
    assert!(e.contains("lift_height_m") && e.contains("positive"), "{e}");
}
