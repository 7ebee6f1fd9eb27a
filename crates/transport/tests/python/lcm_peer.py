#!/usr/bin/env python3
"""A Python LCM peer for pvla-transport's interop tests.

Uses PyPI `lcm` and the classes `lcm-gen -p` generates from
crates/transport/lcmtypes/*.lcm (their directory is argv[1]). It prints,
as JSON, the same summary of a message that the Rust test computes:

  1. decodes `count` messages Rust publishes on `pvla/interop/rust` ("GOT <json>"),
     every kind, and publishes each one re-encoded on `pvla/interop/echo`,
  2. publishes one message of each summarized kind on `pvla/interop/python`
     ("SENT <json>"),
  3. answers one request on `pvla/interop/execute/request` on
     `pvla/interop/execute/reply` ("REPLIED").

    lcm_peer.py <generated-dir> <lcm-url> <count>
"""

import json
import sys

sys.path.insert(0, sys.argv[1])

import lcm  # noqa: E402
import pvla  # noqa: E402
from pvla import (  # noqa: E402
    camera_model_t,
    collision_world_t,
    command_data_t,
    execute_request_t,
    execute_result_t,
    failure_t,
    grasp_t,
    gripper_command_t,
    header_t,
    heartbeat_t,
    heatmap_t,
    joint_trajectory_t,
    observation_data_t,
    observation_t,
    pose_t,
    robot_state_t,
    slot_target_t,
    spatial_target_t,
)

# Every message kind, by the LCM type `pvla.<kind>_t` (see lcm::codec::lcm_type).
KINDS = [
    "spatial_target",
    "observation",
    "execute_request",
    "execute_result",
    "heartbeat",
    "episode_spec",
    "command",
    "apply_report",
    "evaluation",
    "control",
    "description",
    "scene_boxes",
    "grasp_hint_request",
    "grasp_pose",
    "error",
]
TYPES = {}
for _kind in KINDS:
    _cls = getattr(pvla, _kind + "_t")
    TYPES[_cls._get_packed_fingerprint()] = (_kind, _cls)

FAILURE_STAGES = ["grasp", "transfer", "place", "planning", "other"]
COMMAND_KINDS = ["joint_trajectory", "gripper", "end_effector_deltas", "joint_velocities"]
GRIPPER_ACTIONS = ["open", "close"]
SCHEMA_VERSION = 2


def heatmap(has, h):
    if not has:
        return None
    assert len(h.data) == h.height * h.width == h.num_values
    return {"height": h.height, "width": h.width, "sum": sum(h.data)}


def trajectory(has, points):
    return [list(p) for p in points] if has else None


def robot(r):
    out = {"joint_names": list(r.joint_names), "positions": list(r.positions)}
    if r.has_end_effector:
        e = r.end_effector
        out["end_effector"] = {"position": list(e.position), "orientation_xyzw": list(e.orientation_xyzw)}
    return out


def failure(has, f):
    return {"stage": FAILURE_STAGES[f.stage], "reason": f.reason} if has else None


def command(c):
    """A command_data_t as pvla-interface's serde form of Command."""
    kind = COMMAND_KINDS[c.kind]
    arrays = [c.joint_trajectory, c.gripper, c.end_effector_deltas, c.joint_velocities]
    for i, a in enumerate(arrays):
        assert len(a) == (1 if i == c.kind else 0), f"{COMMAND_KINDS[i]} array in a {kind} command"
    body = arrays[c.kind][0]
    out = {"type": kind}
    if kind == "joint_trajectory":
        out.update(joint_names=list(body.joint_names), dt=body.dt, positions=[list(r) for r in body.positions])
    elif kind == "gripper":
        out["action"] = GRIPPER_ACTIONS[body.action]
        if body.has_force_limit:
            out["force_limit_n"] = body.force_limit_n
        if body.has_opening:
            out["opening_m"] = body.opening_m
    elif kind == "end_effector_deltas":
        out.update(rate_hz=body.rate_hz, actions=[list(r) for r in body.actions])
    else:
        out.update(
            rate_hz=body.rate_hz,
            joint_names=list(body.joint_names),
            velocities=[list(r) for r in body.velocities],
            gripper=list(body.gripper),
        )
    return out


def summarize(kind, m):
    h = m.header
    out = {
        "type": kind,
        "schema": h.schema_version,
        "header": {"stamp_ns": h.stamp_ns, "frame_id": h.frame_id, "correlation_id": h.correlation_id},
    }
    if kind == "spatial_target":
        out.update(
            slot=m.slot,
            head=m.head,
            kind=m.kind,
            image_point=list(m.image_point),
            heatmap=heatmap(m.has_heatmap, m.heatmap),
            trajectory=trajectory(m.has_trajectory, m.trajectory),
            robot_position=list(m.robot_position) if m.has_robot_position else None,
        )
    elif kind == "observation":
        o = m.observation
        c = o.camera
        out.update(
            rgb={"width": o.rgb_width, "height": o.rgb_height, "sum": sum(o.rgb)},
            depth={"width": o.depth_width, "height": o.depth_height, "sum": sum(o.depth)}
            if o.has_depth
            else None,
            camera={
                "width": c.width,
                "height": c.height,
                "fx": c.fx,
                "fy": c.fy,
                "cx": c.cx,
                "cy": c.cy,
                "robot_from_camera_translation": list(c.robot_from_camera_translation),
                "robot_from_camera_rotation_xyzw": list(c.robot_from_camera_rotation_xyzw),
            },
            robot=robot(o.robot),
            instruction=o.instruction,
            fields=dict(zip(o.field_keys, o.field_values)),
        )
    elif kind == "execute_request":
        out.update(
            targets=[
                {
                    "slot": t.slot,
                    "kind": t.kind,
                    "position": list(t.position),
                    "orientation_xyzw": list(t.orientation_xyzw) if t.has_orientation else None,
                    "heatmap": heatmap(t.has_heatmap, t.heatmap),
                    "trajectory": trajectory(t.has_trajectory, t.trajectory),
                }
                for t in m.targets
            ],
            robot=robot(m.robot),
            obstacles=[o.name for o in m.collision.obstacles],
        )
    elif kind == "execute_result":
        out.update(
            done=m.done,
            failure=failure(m.has_failure, m.failure),
            commands=[command(c) for c in m.commands],
            timings={"planning_s": m.planning_s, "execution_s": m.execution_s},
        )
    elif kind == "heartbeat":
        out.update(node=m.node, sequence=m.sequence)
    else:
        # Decoded with the generated class; the Rust summary stops here too
        # (tests/common/summary.rs), and the echo below checks every field.
        out["unsupported_by_python_peers"] = kind
    return out


def header(frame, stamp, correlation=0):
    h = header_t()
    h.schema_version = SCHEMA_VERSION
    h.stamp_ns = stamp
    h.frame_id = frame
    h.correlation_id = correlation
    return h


def robot_state(end_effector=False):
    r = robot_state_t()
    r.joint_names = ["waist", "shoulder"]
    r.num_names = 2
    r.positions = [0.25, -0.5]
    r.num_positions = 2
    r.has_end_effector = end_effector
    r.end_effector = pose_t()
    if end_effector:
        r.end_effector.position = [0.25, 0.0, 0.18]
        r.end_effector.orientation_xyzw = [0.0, 0.0, 0.0, 1.0]
    return r


def joint_trajectory_command(names, dt, rows):
    t = joint_trajectory_t()
    t.joint_names, t.num_joints = list(names), len(names)
    t.dt = dt
    t.positions, t.num_steps = [list(r) for r in rows], len(rows)
    c = command_data_t()
    c.kind = COMMAND_KINDS.index("joint_trajectory")
    c.joint_trajectory, c.num_joint_trajectory = [t], 1
    return c


def gripper_command(action, force=None):
    g = gripper_command_t()
    g.action = GRIPPER_ACTIONS.index(action)
    g.has_force_limit = force is not None
    g.force_limit_n = force or 0.0
    g.has_opening, g.opening_m = False, 0.0
    c = command_data_t()
    c.kind = COMMAND_KINDS.index("gripper")
    c.gripper, c.num_gripper = [g], 1
    return c


def python_messages():
    """One message of each summarized kind, built with the generated classes."""
    t = spatial_target_t()
    t.header = header("camera", 11)
    t.slot, t.head, t.kind = "pick", "ofg", "heatmap"
    t.image_point = [0.5, 0.25]
    t.has_heatmap = True
    t.heatmap = heatmap_t()
    t.heatmap.height, t.heatmap.width, t.heatmap.num_values = 2, 3, 6
    t.heatmap.data = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    t.has_trajectory, t.num_waypoints, t.trajectory = True, 2, [[0.1, 0.2], [0.3, 0.4]]
    t.has_robot_position, t.robot_position = True, [0.3, 0.0, 0.05]

    o = observation_t()
    o.header = header("3rd_view_camera", 12)
    d = o.observation = observation_data_t()
    d.rgb_width, d.rgb_height = 4, 2
    d.rgb = bytes(range(24))
    d.rgb_num_bytes = 24
    d.has_depth, d.depth_width, d.depth_height = True, 4, 2
    d.depth = [0.5 * i for i in range(8)]
    d.depth_num_values = 8
    d.camera = camera_model_t()
    d.camera.width, d.camera.height = 4, 2
    d.camera.fx, d.camera.fy, d.camera.cx, d.camera.cy = 600.0, 601.0, 2.0, 1.0
    d.camera.robot_from_camera_translation = [0.0, -0.16, 0.36]
    d.camera.robot_from_camera_rotation_xyzw = [0.0, 0.0, 0.0, 1.0]
    d.robot = robot_state(end_effector=True)
    d.instruction = "put carrot on plate"
    d.field_keys, d.field_values, d.num_fields = ["goal", "source"], ["the plate", "the carrot"], 2

    r = execute_request_t()
    r.header = header("base_link", 13)
    r.step = 0
    s = slot_target_t()
    s.slot, s.head, s.kind = "place", "pointing", "point"
    s.position = [0.2, 0.1, 0.0]
    s.has_orientation, s.orientation_xyzw = False, [0.0, 0.0, 0.0, 0.0]
    s.image_point = [0.7, 0.3]
    s.has_heatmap, s.heatmap = False, heatmap_t()
    s.has_trajectory, s.num_waypoints, s.trajectory = False, 0, []
    s.has_grasp, s.grasp = True, grasp_t()
    s.grasp.position, s.grasp.closing_axis = [0.2, 0.1, 0.01], [0.0, 1.0, 0.0]
    s.grasp.object_width_m, s.grasp.opening_m, s.grasp.surface_z = 0.02, 0.04, 0.03
    r.targets, r.num_targets = [s], 1
    r.robot = robot_state()
    r.observation, r.num_observations = [], 0
    r.collision = collision_world_t()
    r.collision.source = 2  # none
    r.collision.obstacles, r.collision.num_obstacles = [], 0

    res = execute_result_t()
    res.header = header("base_link", 14)
    res.commands = [joint_trajectory_command(["waist"], 0.2, [[0.0], [0.1]]), gripper_command("open")]
    res.num_commands = 2
    res.done, res.has_failure = True, True
    res.failure = failure_t()
    res.failure.stage, res.failure.reason = FAILURE_STAGES.index("transfer"), "dropped it"
    res.planning_s, res.execution_s = 0.01, 0.02

    b = heartbeat_t()
    b.header = header("", 15)
    b.node, b.sequence = "python-peer", 7
    return [("spatial_target", t), ("observation", o), ("execute_request", r), ("execute_result", res), ("heartbeat", b)]


def main():
    generated, url, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    lc = lcm.LCM(url)
    received = []
    requests = []

    def on_rust(channel, data):
        kind, cls = TYPES[data[:8]]
        m = cls.decode(data)
        received.append(summarize(kind, m))
        # The generated class re-encodes what it decoded: Rust checks it is
        # the message it sent, every field of every kind.
        lc.publish("pvla/interop/echo", m.encode())

    def on_request(channel, data):
        requests.append(execute_request_t.decode(data))

    lc.subscribe("pvla/interop/rust", on_rust)
    lc.subscribe("pvla/interop/execute/request", on_request)
    print("READY", flush=True)
    while len(received) < count:
        lc.handle_timeout(100)
    for s in received:
        print("GOT " + json.dumps(s), flush=True)
    for kind, m in python_messages():
        lc.publish("pvla/interop/python", m.encode())
        print("SENT " + json.dumps(summarize(kind, m)), flush=True)
    while not requests:
        lc.handle_timeout(100)
    req = requests[0]
    res = execute_result_t()
    res.header = header("python", req.header.stamp_ns + 1, req.header.correlation_id)
    names = list(req.robot.joint_names)
    res.commands = [joint_trajectory_command(names, 0.1, [list(req.robot.positions)[: len(names)]])]
    res.num_commands = 1
    res.done = len(req.targets) == 2
    res.has_failure, res.failure = False, failure_t()
    res.failure.reason = ""
    res.planning_s, res.execution_s = 0.25, 0.75
    lc.publish("pvla/interop/execute/reply", res.encode())
    print("REPLIED", flush=True)


if __name__ == "__main__":
    main()
