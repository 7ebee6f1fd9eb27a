//! What `tests/python/zenoh_peer.py` prints for a msgpack message it
//! decoded, computed here from the message that was sent: every value of
//! the message, absent optionals as `null`, large arrays (RGB, depth,
//! heatmaps) as their dimensions and sum. Written out field by field, not
//! through the `pvla-interface` serde form, so the comparison checks what
//! the Python decoder read against the Rust values, not one serde form
//! against itself.

use pvla_interface::{
    CameraModel, Command, Failure, GraspPose, Heatmap, Observation, Pose, RobotState, SceneBox,
};
use pvla_transport::{DescriptionKind, Message, SCHEMA_VERSION};
use serde_json::{Value, json};

fn heatmap(h: Option<&Heatmap>) -> Value {
    match h {
        None => Value::Null,
        Some(h) => json!({
            "height": h.height,
            "width": h.width,
            "sum": h.data.iter().map(|v| f64::from(*v)).sum::<f64>(),
        }),
    }
}

fn pose(p: &Pose) -> Value {
    json!({"position": p.position, "orientation_xyzw": p.orientation_xyzw})
}

fn robot(r: &RobotState) -> Value {
    json!({
        "joint_names": r.joint_names,
        "positions": r.positions,
        "end_effector": r.end_effector.as_ref().map(pose),
    })
}

fn camera(c: &CameraModel) -> Value {
    json!({
        "width": c.width, "height": c.height,
        "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
        "robot_from_camera_translation": c.robot_from_camera_translation,
        "robot_from_camera_rotation_xyzw": c.robot_from_camera_rotation_xyzw,
    })
}

fn observation(o: &Observation) -> Value {
    json!({
        "rgb": {"width": o.rgb.width, "height": o.rgb.height,
                "sum": o.rgb.data.iter().map(|b| u64::from(*b)).sum::<u64>()},
        "depth": o.depth.as_ref().map(|d| json!({"width": d.width, "height": d.height,
                "sum": d.data.iter().map(|v| f64::from(*v)).sum::<f64>()})),
        "camera": camera(&o.camera),
        "robot": robot(&o.robot),
        "instruction": o.instruction,
        "fields": o.fields,
    })
}

fn scene_box(b: &SceneBox) -> Value {
    json!({
        "name": b.name,
        "center": b.center,
        "half_extents": b.half_extents,
        "orientation_xyzw": b.orientation_xyzw,
    })
}

fn failure(f: Option<&Failure>) -> Value {
    f.map_or(
        Value::Null,
        |f| json!({"stage": f.stage.as_str(), "reason": f.reason}),
    )
}

fn grasp(g: &GraspPose) -> Value {
    json!({
        "position": g.position,
        "closing_axis": g.closing_axis,
        "yaw": g.yaw,
        "object_width_m": g.object_width_m,
        "opening_m": g.opening_m,
        "support_z": g.support_z,
        "surface_z": g.surface_z,
        "source": g.source.as_str(),
    })
}

fn command(c: &Command) -> Value {
    match c {
        Command::JointTrajectory(t) => json!({
            "type": "joint_trajectory",
            "joint_names": t.joint_names, "dt": t.dt, "positions": t.positions,
        }),
        Command::Gripper(g) => json!({
            "type": "gripper",
            "action": match g.action {
                pvla_interface::GripperAction::Open => "open",
                pvla_interface::GripperAction::Close => "close",
            },
            "force_limit_n": g.force_limit_n,
        }),
        Command::EndEffectorDeltas(d) => json!({
            "type": "end_effector_deltas", "rate_hz": d.rate_hz, "actions": d.actions,
        }),
        Command::JointVelocities(v) => json!({
            "type": "joint_velocities",
            "rate_hz": v.rate_hz, "joint_names": v.joint_names,
            "velocities": v.velocities, "gripper": v.gripper,
        }),
    }
}

fn description(kind: DescriptionKind, json: &str) -> Value {
    match kind {
        DescriptionKind::Executor => {
            let d: pvla_interface::ExecutorDescription = serde_json::from_str(json).unwrap();
            json!({
                "name": d.name, "version": d.version, "kind": d.kind.as_str(),
                "slots": d.slots.iter().map(|s| json!({
                    "slot": s.slot, "kind": s.kind.as_str(), "grasp": s.grasp,
                })).collect::<Vec<_>>(),
                "commands": d.commands.iter().map(|c| c.as_str()).collect::<Vec<_>>(),
                "observe_every_step": d.observe_every_step,
                "capabilities": d.capabilities,
            })
        }
        DescriptionKind::World => {
            let d: pvla_interface::WorldDescription = serde_json::from_str(json).unwrap();
            json!({
                "name": d.name, "version": d.version, "tasks": d.tasks,
                "commands": d.commands.iter().map(|c| c.as_str()).collect::<Vec<_>>(),
                "robot": d.robot, "joint_names": d.joint_names,
                "control_hz": d.control_hz, "camera": camera(&d.camera),
                "capabilities": d.capabilities,
            })
        }
    }
}

/// The JSON line `tests/python/zenoh_peer.py` prints for `message`.
pub fn summary(message: &Message) -> Value {
    let h = message.header();
    let mut out = json!({
        "type": message.kind().as_str(),
        "schema": SCHEMA_VERSION,
        "header": {"stamp_ns": h.stamp_ns, "frame_id": h.frame_id, "correlation_id": h.correlation_id},
    });
    let body = match message {
        Message::SpatialTarget(t) => json!({
            "slot": t.slot, "head": t.head, "kind": t.kind.as_str(),
            "image_point": t.image_point,
            "heatmap": heatmap(t.heatmap.as_ref()),
            "trajectory": t.trajectory,
            "robot_position": t.robot_position,
        }),
        Message::Observation(m) => observation(&m.observation),
        Message::ExecuteRequest(m) => json!({
            "step": m.request.step,
            "targets": m.request.targets.iter().map(|t| json!({
                "slot": t.slot, "head": t.head, "kind": t.kind.as_str(),
                "position": t.position,
                "orientation_xyzw": t.orientation_xyzw,
                "image_point": t.image_point,
                "heatmap": heatmap(t.heatmap.as_ref()),
                "trajectory": t.trajectory,
                "grasp": t.grasp.as_ref().map(grasp),
            })).collect::<Vec<_>>(),
            "robot": robot(&m.request.robot),
            "observation": m.request.observation.as_ref().map(observation),
            "collision": {
                "source": m.request.collision.source.as_str(),
                "obstacles": m.request.collision.obstacles.iter().map(scene_box).collect::<Vec<_>>(),
            },
        }),
        Message::ExecuteResult(r) => json!({
            "commands": r.step.commands.iter().map(command).collect::<Vec<_>>(),
            "done": r.step.done,
            "failure": failure(r.step.failure.as_ref()),
            "timings": {"planning_s": r.step.timings.planning_s,
                        "execution_s": r.step.timings.execution_s},
        }),
        Message::Heartbeat(b) => json!({"node": b.node, "sequence": b.sequence}),
        Message::EpisodeSpec(m) => json!({
            "task": m.episode.task, "episode": m.episode.episode, "seed": m.episode.seed,
        }),
        Message::Command(m) => json!({"command": command(&m.command)}),
        Message::ApplyReport(m) => json!({
            "robot": robot(&m.report.robot),
            "time_s": m.report.time_s,
            "episode_over": m.report.episode_over,
        }),
        Message::Evaluation(m) => json!({
            "success": m.evaluation.success,
            "failure": failure(m.evaluation.failure.as_ref()),
            "facts": m.evaluation.facts,
            "time_s": m.evaluation.time_s,
        }),
        Message::Control(m) => json!({"protocol": m.protocol}),
        Message::Description(m) => json!({
            "protocol": m.protocol,
            "kind": m.kind.as_str(),
            "description": description(m.kind, &m.json),
        }),
        Message::SceneBoxes(m) => json!({
            "boxes": m.boxes.iter().map(scene_box).collect::<Vec<_>>(),
        }),
        Message::GraspHintRequest(m) => json!({"pick": m.pick}),
        Message::GraspPose(m) => json!({"grasp": grasp(&m.grasp)}),
        Message::Error(m) => json!({"kind": m.kind.as_str(), "message": m.message}),
    };
    if let (Value::Object(out), Value::Object(body)) = (&mut out, body) {
        out.extend(body);
    }
    out
}
