#!/usr/bin/env python3
"""A Python Zenoh peer for pvla-transport's interop tests (wire schema 2).

Decodes the msgpack envelopes described in crates/transport/README.md
("MessagePack (Zenoh payloads)") with nothing but `msgpack`, `struct` and
`json`, written from that description and not from the Rust code. Every
body is read key by key and type-checked; what is read is printed as one
JSON summary per message (large arrays reduced to their dimensions and
sum), which the Rust test compares with the message it sent.

    zenoh_peer.py subscribe <endpoint> <key> <count>
    zenoh_peer.py queryable <endpoint> <key>
"""

import json
import struct
import sys

import msgpack
import zenoh

SCHEMA = 2

GEOMETRY_KINDS = ("point", "heatmap", "trajectory")
FAILURE_STAGES = ("grasp", "transfer", "place", "planning", "other")
GRASP_SOURCES = ("perception", "simulator")
COLLISION_SOURCES = ("simulator", "depth", "none")
COMMAND_TYPES = ("joint_trajectory", "gripper", "end_effector_deltas", "joint_velocities")
ERROR_KINDS = ("invalid_request", "invalid_config", "internal", "not_offered")
EXECUTOR_KINDS = ("planner", "policy")


class WireError(ValueError):
    """A message that does not follow the README's description."""


# --- value types -----------------------------------------------------------


def _map(v, path):
    if not isinstance(v, dict):
        raise WireError(f"{path}: expected a map, got {type(v).__name__}")
    return v


def req(m, key, path):
    """A key that must be present (and not nil)."""
    _map(m, path)
    if key not in m or m[key] is None:
        raise WireError(f"{path}: missing `{key}`")
    return m[key]


def opt(m, key, path):
    """An optional key: absent and nil both read as None."""
    return _map(m, path).get(key)


def integer(v, path, signed=False):
    if isinstance(v, bool) or not isinstance(v, int):
        raise WireError(f"{path}: expected an int, got {v!r}")
    if v < 0 and not signed:
        raise WireError(f"{path}: expected an unsigned int, got {v}")
    return v


def real(v, path):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WireError(f"{path}: expected a float, got {v!r}")
    return float(v)


def text(v, path):
    if not isinstance(v, str):
        raise WireError(f"{path}: expected a str, got {v!r}")
    return v


def boolean(v, path):
    if not isinstance(v, bool):
        raise WireError(f"{path}: expected a bool, got {v!r}")
    return v


def binary(v, path):
    if not isinstance(v, bytes):
        raise WireError(f"{path}: expected a bin, got {type(v).__name__}")
    return v


def array(v, path, item, n=None):
    if not isinstance(v, list):
        raise WireError(f"{path}: expected an array, got {type(v).__name__}")
    if n is not None and len(v) != n:
        raise WireError(f"{path}: expected {n} values, got {len(v)}")
    return [item(x, f"{path}[{i}]") for i, x in enumerate(v)]


def reals(n=None):
    return lambda v, path: array(v, path, real, n)


def enum(v, path, names):
    text(v, path)
    if v not in names:
        raise WireError(f"{path}: `{v}` is none of {', '.join(names)}")
    return v


def f32bin(v, path):
    data = binary(v, path)
    if len(data) % 4:
        raise WireError(f"{path}: f32 bin of {len(data)} bytes")
    return struct.unpack(f"<{len(data) // 4}f", data)


def string_map(v, path, value):
    return {text(k, f"{path} key"): value(x, f"{path}.{k}") for k, x in _map(v, path).items()}


# --- shared parts ----------------------------------------------------------


def heatmap(m, path):
    if m is None:
        return None
    height = integer(req(m, "height", path), f"{path}.height")
    width = integer(req(m, "width", path), f"{path}.width")
    values = f32bin(req(m, "data", path), f"{path}.data")
    if len(values) != height * width:
        raise WireError(f"{path}: {len(values)} values, expected {height}x{width}")
    return {"height": height, "width": width, "sum": sum(values)}


def trajectory(v, path):
    if v is None:
        return None
    return array(v, path, reals(2))


def pose(m, path):
    if m is None:
        return None
    return {
        "position": reals(3)(req(m, "position", path), f"{path}.position"),
        "orientation_xyzw": reals(4)(req(m, "orientation_xyzw", path), f"{path}.orientation_xyzw"),
    }


def robot(m, path):
    return {
        "joint_names": array(req(m, "joint_names", path), f"{path}.joint_names", text),
        "positions": reals()(req(m, "positions", path), f"{path}.positions"),
        "end_effector": pose(opt(m, "end_effector", path), f"{path}.end_effector"),
    }


def camera(m, path):
    out = {k: integer(req(m, k, path), f"{path}.{k}") for k in ("width", "height")}
    out.update({k: real(req(m, k, path), f"{path}.{k}") for k in ("fx", "fy", "cx", "cy")})
    out["robot_from_camera_translation"] = reals(3)(
        req(m, "robot_from_camera_translation", path), f"{path}.robot_from_camera_translation"
    )
    out["robot_from_camera_rotation_xyzw"] = reals(4)(
        req(m, "robot_from_camera_rotation_xyzw", path), f"{path}.robot_from_camera_rotation_xyzw"
    )
    return out


def observation(m, path):
    rgb = req(m, "rgb", path)
    width = integer(req(rgb, "width", f"{path}.rgb"), f"{path}.rgb.width")
    height = integer(req(rgb, "height", f"{path}.rgb"), f"{path}.rgb.height")
    data = binary(req(rgb, "data", f"{path}.rgb"), f"{path}.rgb.data")
    if len(data) != width * height * 3:
        raise WireError(f"{path}.rgb: {len(data)} bytes, expected {width}x{height}x3")
    depth = opt(m, "depth", path)
    if depth is not None:
        dw = integer(req(depth, "width", f"{path}.depth"), f"{path}.depth.width")
        dh = integer(req(depth, "height", f"{path}.depth"), f"{path}.depth.height")
        values = f32bin(req(depth, "data", f"{path}.depth"), f"{path}.depth.data")
        if len(values) != dw * dh:
            raise WireError(f"{path}.depth: {len(values)} values, expected {dw}x{dh}")
        depth = {"width": dw, "height": dh, "sum": sum(values)}
    fields = opt(m, "fields", path)
    return {
        "rgb": {"width": width, "height": height, "sum": sum(data)},
        "depth": depth,
        "camera": camera(req(m, "camera", path), f"{path}.camera"),
        "robot": robot(req(m, "robot", path), f"{path}.robot"),
        "instruction": text(req(m, "instruction", path), f"{path}.instruction"),
        "fields": {} if fields is None else string_map(fields, f"{path}.fields", text),
    }


def scene_box(m, path):
    return {
        "name": text(req(m, "name", path), f"{path}.name"),
        "center": reals(3)(req(m, "center", path), f"{path}.center"),
        "half_extents": reals(3)(req(m, "half_extents", path), f"{path}.half_extents"),
        "orientation_xyzw": reals(4)(req(m, "orientation_xyzw", path), f"{path}.orientation_xyzw"),
    }


def failure(m, path):
    if m is None:
        return None
    return {
        "stage": enum(req(m, "stage", path), f"{path}.stage", FAILURE_STAGES),
        "reason": text(req(m, "reason", path), f"{path}.reason"),
    }


def grasp(m, path):
    if m is None:
        return None
    out = {
        "position": reals(3)(req(m, "position", path), f"{path}.position"),
        "closing_axis": reals(3)(req(m, "closing_axis", path), f"{path}.closing_axis"),
    }
    for k in ("yaw", "object_width_m", "opening_m", "support_z", "surface_z"):
        out[k] = real(req(m, k, path), f"{path}.{k}")
    out["source"] = enum(req(m, "source", path), f"{path}.source", GRASP_SOURCES)
    return out


def command(m, path):
    kind = enum(req(m, "type", path), f"{path}.type", COMMAND_TYPES)
    out = {"type": kind}
    if kind == "joint_trajectory":
        out["joint_names"] = array(req(m, "joint_names", path), f"{path}.joint_names", text)
        out["dt"] = real(req(m, "dt", path), f"{path}.dt")
        out["positions"] = array(req(m, "positions", path), f"{path}.positions", reals())
    elif kind == "gripper":
        out["action"] = enum(req(m, "action", path), f"{path}.action", ("open", "close"))
        limit = opt(m, "force_limit_n", path)
        out["force_limit_n"] = None if limit is None else real(limit, f"{path}.force_limit_n")
        opening = opt(m, "opening_m", path)
        if opening is not None:
            out["opening_m"] = real(opening, f"{path}.opening_m")
    elif kind == "end_effector_deltas":
        out["rate_hz"] = real(req(m, "rate_hz", path), f"{path}.rate_hz")
        out["actions"] = array(req(m, "actions", path), f"{path}.actions", reals(7))
    else:
        out["rate_hz"] = real(req(m, "rate_hz", path), f"{path}.rate_hz")
        out["joint_names"] = array(req(m, "joint_names", path), f"{path}.joint_names", text)
        out["velocities"] = array(req(m, "velocities", path), f"{path}.velocities", reals())
        out["gripper"] = reals()(req(m, "gripper", path), f"{path}.gripper")
    return out


def check_geometry(kind, hm, traj, path):
    if kind == "heatmap" and hm is None:
        raise WireError(f"{path} is of kind heatmap but carries no heatmap")
    if kind == "trajectory" and traj is None:
        raise WireError(f"{path} is of kind trajectory but carries no trajectory")


def slot_target(m, path):
    kind = enum(req(m, "kind", path), f"{path}.kind", GEOMETRY_KINDS)
    hm = heatmap(opt(m, "heatmap", path), f"{path}.heatmap")
    traj = trajectory(opt(m, "trajectory", path), f"{path}.trajectory")
    check_geometry(kind, hm, traj, path)
    orientation = opt(m, "orientation_xyzw", path)
    return {
        "slot": text(req(m, "slot", path), f"{path}.slot"),
        "head": text(req(m, "head", path), f"{path}.head"),
        "kind": kind,
        "position": reals(3)(req(m, "position", path), f"{path}.position"),
        "orientation_xyzw": None
        if orientation is None
        else reals(4)(orientation, f"{path}.orientation_xyzw"),
        "image_point": reals(2)(req(m, "image_point", path), f"{path}.image_point"),
        "heatmap": hm,
        "trajectory": traj,
        "grasp": grasp(opt(m, "grasp", path), f"{path}.grasp"),
    }


def command_type(v, path):
    return enum(v, path, COMMAND_TYPES)


def description_json(kind, data, path):
    """The description's JSON text, checked to parse as `kind`, defaults filled."""
    try:
        d = json.loads(text(data, path))
    except json.JSONDecodeError as e:
        raise WireError(f"{path}: the {kind} description does not parse: {e}") from e
    _map(d, path)
    out = {k: text(req(d, k, path), f"{path}.{k}") for k in ("name", "version")}
    if kind == "executor":
        out["kind"] = enum(req(d, "kind", path), f"{path}.kind", EXECUTOR_KINDS)
        out["slots"] = [
            {
                "slot": text(req(s, "slot", f"{path}.slots[{i}]"), f"{path}.slots[{i}].slot"),
                "kind": enum(req(s, "kind", f"{path}.slots[{i}]"), f"{path}.slots[{i}].kind", GEOMETRY_KINDS),
                "grasp": boolean(s.get("grasp", False), f"{path}.slots[{i}].grasp"),
            }
            for i, s in enumerate(array(req(d, "slots", path), f"{path}.slots", _map))
        ]
        out["commands"] = array(req(d, "commands", path), f"{path}.commands", command_type)
        out["observe_every_step"] = boolean(d.get("observe_every_step", False), f"{path}.observe_every_step")
    else:
        out["tasks"] = array(req(d, "tasks", path), f"{path}.tasks", text)
        out["commands"] = array(req(d, "commands", path), f"{path}.commands", command_type)
        out["robot"] = text(req(d, "robot", path), f"{path}.robot")
        out["joint_names"] = array(req(d, "joint_names", path), f"{path}.joint_names", text)
        out["control_hz"] = real(req(d, "control_hz", path), f"{path}.control_hz")
        out["camera"] = camera(req(d, "camera", path), f"{path}.camera")
    out["capabilities"] = array(d.get("capabilities", []), f"{path}.capabilities", text)
    return out


# --- bodies ----------------------------------------------------------------


def body_spatial_target(b):
    kind = enum(req(b, "kind", "body"), "body.kind", GEOMETRY_KINDS)
    hm = heatmap(opt(b, "heatmap", "body"), "body.heatmap")
    traj = trajectory(opt(b, "trajectory", "body"), "body.trajectory")
    check_geometry(kind, hm, traj, "body")
    position = opt(b, "robot_position", "body")
    return {
        "slot": text(req(b, "slot", "body"), "body.slot"),
        "head": text(req(b, "head", "body"), "body.head"),
        "kind": kind,
        "image_point": reals(2)(req(b, "image_point", "body"), "body.image_point"),
        "heatmap": hm,
        "trajectory": traj,
        "robot_position": None if position is None else reals(3)(position, "body.robot_position"),
    }


def body_execute_request(b):
    obs = opt(b, "observation", "body")
    collision = req(b, "collision", "body")
    return {
        "step": integer(req(b, "step", "body"), "body.step"),
        "targets": array(req(b, "targets", "body"), "body.targets", slot_target),
        "robot": robot(req(b, "robot", "body"), "body.robot"),
        "observation": None if obs is None else observation(obs, "body.observation"),
        "collision": {
            "source": enum(req(collision, "source", "body.collision"), "body.collision.source", COLLISION_SOURCES),
            "obstacles": array(
                req(collision, "obstacles", "body.collision"), "body.collision.obstacles", scene_box
            ),
        },
    }


def body_execute_result(b):
    commands = opt(b, "commands", "body")
    timings = opt(b, "timings", "body")
    return {
        "commands": [] if commands is None else array(commands, "body.commands", command),
        "done": boolean(req(b, "done", "body"), "body.done"),
        "failure": failure(opt(b, "failure", "body"), "body.failure"),
        "timings": {"planning_s": 0.0, "execution_s": 0.0}
        if timings is None
        else {k: real(req(timings, k, "body.timings"), f"body.timings.{k}") for k in ("planning_s", "execution_s")},
    }


def body_episode_spec(b):
    seed = opt(b, "seed", "body")
    return {
        "task": text(req(b, "task", "body"), "body.task"),
        "episode": integer(req(b, "episode", "body"), "body.episode"),
        "seed": None if seed is None else integer(seed, "body.seed"),
    }


def body_evaluation(b):
    facts = opt(b, "facts", "body")
    return {
        "success": boolean(req(b, "success", "body"), "body.success"),
        "failure": failure(opt(b, "failure", "body"), "body.failure"),
        "facts": {} if facts is None else string_map(facts, "body.facts", boolean),
        "time_s": real(req(b, "time_s", "body"), "body.time_s"),
    }


def body_description(b):
    kind = enum(req(b, "kind", "body"), "body.kind", ("executor", "world"))
    return {
        "protocol": integer(req(b, "protocol", "body"), "body.protocol"),
        "kind": kind,
        "description": description_json(kind, req(b, "json", "body"), "body.json"),
    }


BODIES = {
    "spatial_target": body_spatial_target,
    "observation": lambda b: observation(b, "body"),
    "execute_request": body_execute_request,
    "execute_result": body_execute_result,
    "heartbeat": lambda b: {
        "node": text(req(b, "node", "body"), "body.node"),
        "sequence": integer(req(b, "sequence", "body"), "body.sequence"),
    },
    "episode_spec": body_episode_spec,
    "command": lambda b: {"command": command(b, "body")},
    "apply_report": lambda b: {
        "robot": robot(req(b, "robot", "body"), "body.robot"),
        "time_s": real(req(b, "time_s", "body"), "body.time_s"),
        "episode_over": boolean(req(b, "episode_over", "body"), "body.episode_over"),
    },
    "evaluation": body_evaluation,
    "control": lambda b: {"protocol": integer(req(b, "protocol", "body"), "body.protocol")},
    "description": body_description,
    "scene_boxes": lambda b: {"boxes": array(req(b, "boxes", "body"), "body.boxes", scene_box)},
    "grasp_hint_request": lambda b: {"pick": reals(3)(req(b, "pick", "body"), "body.pick")},
    "grasp_pose": lambda b: {"grasp": grasp(b, "body")},
    "error": lambda b: {
        "kind": enum(req(b, "kind", "body"), "body.kind", ERROR_KINDS),
        "message": text(req(b, "message", "body"), "body.message"),
    },
}


def decode(payload):
    """The summary of one msgpack envelope; WireError if it is not one."""
    envelope = _map(msgpack.unpackb(payload, raw=False), "envelope")
    schema = integer(req(envelope, "schema", "envelope"), "schema")
    if schema != SCHEMA:
        raise WireError(f"schema {schema}, this peer reads {SCHEMA}")
    kind = text(req(envelope, "type", "envelope"), "type")
    if kind not in BODIES:
        raise WireError(f"unknown type `{kind}`")
    h = req(envelope, "header", "envelope")
    header = {
        "stamp_ns": integer(req(h, "stamp_ns", "header"), "header.stamp_ns", signed=True),
        "frame_id": text(req(h, "frame_id", "header"), "header.frame_id"),
        "correlation_id": integer(req(h, "correlation_id", "header"), "header.correlation_id"),
    }
    out = {"type": kind, "schema": schema, "header": header}
    try:
        out.update(BODIES[kind](req(envelope, "body", "envelope")))
    except WireError as e:
        raise WireError(f"{kind}: {e}") from e
    return out


# --- Zenoh -----------------------------------------------------------------


def session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def subscribe(endpoint, key, count):
    s = session(endpoint)
    sub = s.declare_subscriber(key)
    print("READY", flush=True)
    for _ in range(count):
        sample = sub.recv()
        print(json.dumps(decode(sample.payload.to_bytes())), flush=True)
    s.close()


def execute_step(request):
    """The step this peer answers `request` (a decoded execute_request) with:
    built from what it read, so the Rust side sees that it read it."""
    r = request["robot"]
    pick = next(t for t in request["targets"] if t["grasp"] is not None)
    obs = request["observation"]
    reason = ", ".join(
        [
            f"step {request['step']}",
            "slots " + "+".join(t["slot"] for t in request["targets"]),
            f"{pick['slot']} opening {pick['grasp']['opening_m']}",
            f"{request['collision']['source']} obstacles "
            + "+".join(o["name"] for o in request["collision"]["obstacles"]),
            "no observation" if obs is None else f"observation {obs['rgb']['width']}x{obs['rgb']['height']}",
        ]
    )
    return {
        "commands": [
            {
                "type": "joint_trajectory",
                "joint_names": r["joint_names"],
                "dt": 0.1,
                "positions": [r["positions"], [p + 0.5 for p in r["positions"]]],
            },
            # force_limit_n left out: the world's default.
            {"type": "gripper", "action": "close"},
        ],
        "done": True,
        "failure": {"stage": "place", "reason": reason},
        "timings": {"planning_s": 0.5, "execution_s": 1.5},
    }


def queryable(endpoint, key):
    s = session(endpoint)
    q = s.declare_queryable(key)
    print("READY", flush=True)
    query = q.recv()
    request = decode(query.payload.to_bytes())
    if request["type"] != "execute_request":
        raise WireError(f"expected an execute_request, got {request['type']}")
    reply = {
        "schema": SCHEMA,
        "type": "execute_result",
        "header": {
            "stamp_ns": request["header"]["stamp_ns"] + 1,
            "frame_id": "python",
            "correlation_id": request["header"]["correlation_id"],
        },
        "body": execute_step(request),
    }
    query.reply(query.key_expr, msgpack.packb(reply, use_bin_type=True))
    query.drop()
    print("REPLIED", flush=True)
    s.close()


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "subscribe":
        subscribe(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    elif mode == "queryable":
        queryable(sys.argv[2], sys.argv[3])
    else:
        sys.exit(f"unknown mode {mode}")
