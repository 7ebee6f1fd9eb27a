//! Sample messages shared by the integration tests: one of each kind, with
//! every optional part present in at least one of them.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::f64::consts::FRAC_1_SQRT_2;

use pvla_interface::{
    ApplyReport, CameraModel, CollisionSource, CollisionWorld, Command, DepthImage,
    EndEffectorDeltas, EpisodeSpec, Evaluation, ExecuteRequest, ExecuteStep, ExecutionTimings,
    ExecutorDescription, ExecutorKind, Failure, FailureStage, GeometryKind, GraspPose, GraspSource,
    GripperAction, GripperCommand, Heatmap, JointTrajectory, JointVelocities, Observation, Pose,
    RgbImage, RobotState, SceneBox, SlotTarget,
};
use pvla_transport::{
    ApplyReportMsg, CommandMsg, ControlMsg, DescriptionMsg, EpisodeSpecMsg, ErrorKind, ErrorMsg,
    EvaluationMsg, ExecuteRequestMsg, ExecuteResult, GraspHintRequest, GraspPoseMsg, Header,
    Heartbeat, Message, ObservationMsg, SceneBoxesMsg, SpatialTarget,
};

pub fn header(frame: &str, stamp_ns: i64) -> Header {
    Header {
        stamp_ns,
        frame_id: frame.to_string(),
        correlation_id: 0,
    }
}

pub fn heatmap(h: usize, w: usize) -> Heatmap {
    Heatmap {
        height: h,
        width: w,
        data: (0..h * w).map(|i| (i as f32) * 0.25 - 3.0).collect(),
    }
}

pub fn point_target() -> SpatialTarget {
    SpatialTarget {
        header: header("camera", 1_700_000_000_123_456_789),
        slot: "place".into(),
        head: "pointing".into(),
        kind: GeometryKind::Point,
        image_point: [0.625, 0.4375],
        heatmap: None,
        trajectory: None,
        robot_position: Some([0.31, -0.05, 0.02]),
    }
}

pub fn heatmap_target() -> SpatialTarget {
    SpatialTarget {
        header: header("camera", 1_700_000_000_000_000_001),
        slot: "pick".into(),
        head: "ofg".into(),
        kind: GeometryKind::Heatmap,
        image_point: [0.25, 0.75],
        heatmap: Some(heatmap(4, 6)),
        trajectory: None,
        robot_position: None,
    }
}

pub fn trajectory_target() -> SpatialTarget {
    SpatialTarget {
        header: header("camera", 42),
        slot: "trace".into(),
        head: "vtg".into(),
        kind: GeometryKind::Trajectory,
        image_point: [0.1, 0.2],
        heatmap: None,
        trajectory: Some((0..8).map(|i| [0.1 * i as f64, 0.05 * i as f64]).collect()),
        robot_position: None,
    }
}

pub fn camera(width: u32, height: u32) -> CameraModel {
    CameraModel::pinhole(
        (width, height),
        [623.588, 623.588],
        [319.501, 239.545],
        (
            [0.0, -0.16, 0.36],
            [-0.09263245, 0.35892478, 0.23209205, 0.8992917],
        ),
    )
}

pub fn robot() -> RobotState {
    RobotState {
        joint_names: [
            "waist",
            "shoulder",
            "elbow",
            "forearm_roll",
            "wrist_angle",
            "wrist_rotate",
        ]
        .map(String::from)
        .to_vec(),
        positions: vec![-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015],
        end_effector: Some(Pose {
            position: [0.25, 0.0, 0.18],
            orientation_xyzw: [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2],
        }),
    }
}

pub fn grasp() -> GraspPose {
    GraspPose {
        position: [0.3, 0.02, 0.015],
        closing_axis: [0.0, 1.0, 0.0],
        yaw: 0.0,
        object_width_m: 0.02,
        opening_m: 0.04,
        support_z: 0.0,
        surface_z: 0.03,
        source: GraspSource::Perception,
        object_centre: Some([0.31, 0.02]),
    }
}

/// An RGB-D observation of `width` x `height` with deterministic content.
pub fn observation(width: u32, height: u32) -> ObservationMsg {
    let n = (width * height) as usize;
    let mut fields = BTreeMap::new();
    fields.insert("source".to_string(), "the spoon".to_string());
    fields.insert("goal".to_string(), "the towel".to_string());
    ObservationMsg {
        header: header("3rd_view_camera", 1_700_000_000_500_000_000),
        observation: Observation {
            rgb: RgbImage {
                width,
                height,
                data: (0..n * 3).map(|i| (i * 7 % 251) as u8).collect(),
            },
            depth: Some(DepthImage {
                width,
                height,
                data: (0..n).map(|i| 0.5 + (i % 97) as f32 * 0.01).collect(),
            }),
            camera: camera(width, height),
            robot: robot(),
            instruction: "put the spoon on the towel".into(),
            fields,
        },
    }
}

pub fn execute_request() -> ExecuteRequestMsg {
    ExecuteRequestMsg {
        header: header("base_link", 7),
        request: ExecuteRequest {
            targets: vec![
                SlotTarget {
                    slot: "pick".into(),
                    head: "ofg".into(),
                    kind: GeometryKind::Heatmap,
                    position: [0.3, 0.02, 0.01],
                    orientation_xyzw: Some([
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                    ]),
                    image_point: [0.4, 0.6],
                    heatmap: Some(heatmap(3, 3)),
                    trajectory: None,
                    grasp: Some(grasp()),
                },
                SlotTarget {
                    slot: "place".into(),
                    head: "pointing".into(),
                    kind: GeometryKind::Point,
                    position: [0.25, -0.1, 0.03],
                    orientation_xyzw: None,
                    image_point: [0.7, 0.55],
                    heatmap: None,
                    trajectory: Some(vec![[0.4, 0.6], [0.7, 0.55]]),
                    grasp: None,
                },
            ],
            step: 0,
            robot: robot(),
            observation: Some(observation(4, 3).observation),
            collision: CollisionWorld {
                source: CollisionSource::Depth,
                obstacles: vec![table()],
            },
        },
    }
}

pub fn table() -> SceneBox {
    SceneBox {
        name: "table".into(),
        center: [0.3, 0.0, -0.01],
        half_extents: [0.4, 0.6, 0.01],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    }
}

/// One command of each kind.
pub fn commands() -> Vec<Command> {
    vec![
        Command::JointTrajectory(JointTrajectory {
            joint_names: vec!["waist".into(), "shoulder".into()],
            dt: 0.2,
            positions: vec![vec![0.0, 0.1], vec![0.05, 0.15], vec![0.1, 0.2]],
        }),
        Command::Gripper(GripperCommand {
            action: GripperAction::Close,
            force_limit_n: Some(5.0),
            opening_m: None,
        }),
        Command::Gripper(GripperCommand {
            action: GripperAction::Open,
            force_limit_n: None,
            opening_m: None,
        }),
        Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[0.01, 0.0, -0.02, 0.0, 0.0, 0.1, 1.0]; 4],
        }),
        Command::JointVelocities(JointVelocities {
            rate_hz: 15.0,
            joint_names: vec!["j1".into(), "j2".into()],
            velocities: vec![vec![0.1, -0.2], vec![0.0, 0.3]],
            gripper: vec![1.0, 0.25],
        }),
    ]
}

pub fn execute_result() -> ExecuteResult {
    ExecuteResult {
        header: header("base_link", 8),
        step: ExecuteStep {
            commands: commands(),
            done: true,
            failure: Some(Failure {
                stage: FailureStage::Grasp,
                reason: "fingers closed on nothing".into(),
            }),
            timings: ExecutionTimings {
                planning_s: 0.031,
                execution_s: 2.5,
            },
            plans: Vec::new(),
            observe_next: false,
        },
    }
}

pub fn heartbeat() -> Heartbeat {
    Heartbeat {
        header: header("", 9),
        node: "executor/widowx-sim".into(),
        sequence: 12345,
    }
}

/// One message of every kind (and of every target geometry).
pub fn samples() -> Vec<Message> {
    vec![
        point_target().into(),
        heatmap_target().into(),
        trajectory_target().into(),
        observation(8, 6).into(),
        execute_request().into(),
        execute_result().into(),
        ExecuteResult {
            header: header("base_link", 10),
            step: ExecuteStep {
                commands: vec![],
                done: false,
                failure: None,
                timings: ExecutionTimings::default(),
                plans: Vec::new(),
                observe_next: false,
            },
        }
        .into(),
        heartbeat().into(),
        EpisodeSpecMsg {
            header: header("", 11),
            episode: EpisodeSpec {
                task: "spoon_on_towel".into(),
                episode: 7,
                seed: Some(u64::MAX - 1),
            },
        }
        .into(),
        CommandMsg {
            header: header("base_link", 12),
            command: commands()[3].clone(),
        }
        .into(),
        ApplyReportMsg {
            header: header("base_link", 13),
            report: ApplyReport {
                robot: robot(),
                time_s: 1.25,
                episode_over: false,
            },
        }
        .into(),
        EvaluationMsg {
            header: header("", 14),
            evaluation: Evaluation {
                success: false,
                failure: Some(Failure {
                    stage: FailureStage::Place,
                    reason: "spoon 4 cm off the towel".into(),
                }),
                facts: [
                    ("grasped".to_string(), true),
                    ("on_target".to_string(), false),
                ]
                .into_iter()
                .collect(),
                time_s: 12.0,
            },
        }
        .into(),
        ControlMsg {
            header: header("", 15),
            protocol: 2,
        }
        .into(),
        DescriptionMsg::executor(
            header("", 16),
            2,
            &ExecutorDescription {
                name: "stepper".into(),
                version: "1".into(),
                kind: ExecutorKind::Policy,
                slots: vec![],
                commands: vec![pvla_interface::CommandKind::EndEffectorDeltas],
                observe_every_step: true,
                capabilities: vec![],
            },
        )
        .into(),
        SceneBoxesMsg {
            header: header("base_link", 17),
            boxes: vec![table(), table()],
        }
        .into(),
        GraspHintRequest {
            header: header("base_link", 18),
            pick: [0.3, 0.02, 0.0],
        }
        .into(),
        GraspPoseMsg {
            header: header("base_link", 19),
            grasp: grasp(),
        }
        .into(),
        ErrorMsg {
            header: header("", 20),
            kind: ErrorKind::NotOffered,
            message: "world `sim` does not offer `grasp_hint`".into(),
        }
        .into(),
    ]
}

/// Serves `handler` on `key` of `transport` and asserts that an execute
/// request sent there comes back as a result that is `done`.
pub fn assert_serves_execute(
    transport: &pvla_transport::BlockingTransport,
    key: &str,
    handler: pvla_transport::RequestHandler,
) {
    let _service = transport.serve(key, handler).unwrap();
    let wait = std::time::Duration::from_secs(10);
    match transport
        .request(key, &execute_request().into(), wait)
        .unwrap()
    {
        Message::ExecuteResult(r) => assert!(r.step.done),
        other => panic!("{other:?}"),
    }
}

#[allow(unused_imports)] // the tests that need external software use these
pub use pvla_test_support::{python_has, require};
