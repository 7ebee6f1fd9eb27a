#!/usr/bin/env python3
"""A Python LCM peer for pvla-transport's interop tests.

Uses PyPI `lcm` and the classes `lcm-gen -p` generates from
crates/transport/lcmtypes/*.lcm (their directory is argv[1]). It prints,
as JSON, the same summary of a message that the Rust test computes:

  1. decodes `count` messages Rust publishes on `pvla/interop/rust` ("GOT <json>"),
  2. publishes one message of each kind on `pvla/interop/python` ("SENT <json>"),
  3. answers one request on `pvla/interop/execute/request` on
     `pvla/interop/execute/reply` ("REPLIED").

    lcm_peer.py <generated-dir> <lcm-url> <count>
"""

import json
import sys

sys.path.insert(0, sys.argv[1])

import lcm  # noqa: E402
from pvla import (  # noqa: E402
    camera_model_t,
    execute_request_t,
    execute_result_t,
    header_t,
    heartbeat_t,
    heatmap_t,
    joint_trajectory_t,
    observation_t,
    robot_state_t,
    slot_target_t,
    spatial_target_t,
)

TYPES = {
    spatial_target_t._get_packed_fingerprint(): ("spatial_target", spatial_target_t),
    observation_t._get_packed_fingerprint(): ("observation", observation_t),
    execute_request_t._get_packed_fingerprint(): ("execute_request", execute_request_t),
    execute_result_t._get_packed_fingerprint(): ("execute_result", execute_result_t),
    heartbeat_t._get_packed_fingerprint(): ("heartbeat", heartbeat_t),
}


def heatmap(has, h):
    if not has:
        return None
    assert len(h.data) == h.height * h.width == h.num_values
    return {"height": h.height, "width": h.width, "sum": sum(h.data)}


def trajectory(has, points):
    return [list(p) for p in points] if has else None


def robot(r):
    return {"joint_names": list(r.joint_names), "positions": list(r.positions)}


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
        c = m.camera
        out.update(
            rgb={"width": m.rgb_width, "height": m.rgb_height, "sum": sum(m.rgb)},
            depth={"width": m.depth_width, "height": m.depth_height, "sum": sum(m.depth)}
            if m.has_depth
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
            robot=robot(m.robot),
            instruction=m.instruction,
            fields=dict(zip(m.field_keys, m.field_values)),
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
            obstacles=[o.name for o in m.obstacles],
        )
    elif kind == "execute_result":
        t = m.trajectory
        out.update(
            success=m.success,
            failure={"stage": m.failure_stage, "reason": m.failure_reason} if m.has_failure else None,
            trajectory={"joint_names": list(t.joint_names), "dt": t.dt, "positions": [list(r) for r in t.positions]}
            if m.has_trajectory
            else None,
            timings={"planning_s": m.planning_s, "execution_s": m.execution_s},
        )
    elif kind == "heartbeat":
        out.update(node=m.node, sequence=m.sequence)
    return out


def header(frame, stamp, correlation=0):
    h = header_t()
    h.schema_version = 1
    h.stamp_ns = stamp
    h.frame_id = frame
    h.correlation_id = correlation
    return h


def robot_state():
    r = robot_state_t()
    r.joint_names = ["waist", "shoulder"]
    r.num_names = 2
    r.positions = [0.25, -0.5]
    r.num_positions = 2
    return r


def python_messages():
    """One message of each kind, built with the generated classes."""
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
    o.rgb_width, o.rgb_height = 4, 2
    o.rgb = bytes(range(24))
    o.rgb_num_bytes = 24
    o.has_depth, o.depth_width, o.depth_height = True, 4, 2
    o.depth = [0.5 * i for i in range(8)]
    o.depth_num_values = 8
    o.camera = camera_model_t()
    o.camera.width, o.camera.height = 4, 2
    o.camera.fx, o.camera.fy, o.camera.cx, o.camera.cy = 600.0, 601.0, 2.0, 1.0
    o.camera.robot_from_camera_translation = [0.0, -0.16, 0.36]
    o.camera.robot_from_camera_rotation_xyzw = [0.0, 0.0, 0.0, 1.0]
    o.robot = robot_state()
    o.instruction = "put carrot on plate"
    o.field_keys, o.field_values, o.num_fields = ["goal", "source"], ["the plate", "the carrot"], 2

    r = execute_request_t()
    r.header = header("base_link", 13)
    s = slot_target_t()
    s.slot, s.head, s.kind = "place", "pointing", "point"
    s.position = [0.2, 0.1, 0.0]
    s.has_orientation, s.orientation_xyzw = False, [0.0, 0.0, 0.0, 0.0]
    s.image_point = [0.7, 0.3]
    s.has_heatmap, s.heatmap = False, heatmap_t()
    s.has_trajectory, s.num_waypoints, s.trajectory = False, 0, []
    r.targets, r.num_targets = [s], 1
    r.robot = robot_state()
    r.obstacles, r.num_obstacles = [], 0

    res = execute_result_t()
    res.header = header("base_link", 14)
    res.success, res.has_failure = False, True
    res.failure_stage, res.failure_reason = "transfer", "dropped it"
    res.has_trajectory = True
    res.trajectory = joint_trajectory_t()
    res.trajectory.joint_names, res.trajectory.num_joints = ["waist"], 1
    res.trajectory.dt = 0.2
    res.trajectory.positions, res.trajectory.num_steps = [[0.0], [0.1]], 2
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
        received.append(summarize(kind, cls.decode(data)))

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
    res.success = len(req.targets) == 2
    res.has_failure, res.failure_stage, res.failure_reason = False, "", ""
    res.has_trajectory = True
    res.trajectory = joint_trajectory_t()
    res.trajectory.joint_names = list(req.robot.joint_names)
    res.trajectory.num_joints = len(res.trajectory.joint_names)
    res.trajectory.dt = 0.1
    res.trajectory.positions = [list(req.robot.positions)[: res.trajectory.num_joints]]
    res.trajectory.num_steps = 1
    res.planning_s, res.execution_s = 0.25, 0.75
    lc.publish("pvla/interop/execute/reply", res.encode())
    print("REPLIED", flush=True)


if __name__ == "__main__":
    main()
