"""The pvla wire, schema 2, for the messages a world server reads and writes.

Written from crates/transport/README.md ("MessagePack (Zenoh payloads)"):
one msgpack map per message, `{schema, type, header, body}`, string keys,
RGB bytes and f32 arrays as `bin` (f32 little-endian). Only the kinds the
world protocol uses are here: the requests `control`, `episode_spec`,
`command`, `grasp_hint_request`, and the replies `description`,
`observation`, `apply_report`, `evaluation`, `scene_boxes`, `error`.

Every request body is read key by key and type-checked, so a malformed one
is refused with a message naming the key path (`body.actions[3][6]`), not
with a Python traceback. The command checks are the interface's
`Command::validate` (crates/interface/src/command.rs): the server checks
again what a well-behaved client already checked, as the Rust server does.
"""

from __future__ import annotations

import math
import time

import msgpack

SCHEMA = 2
PROTOCOL = 2

COMMAND_TYPES = ("joint_trajectory", "gripper", "end_effector_deltas", "joint_velocities")
ERROR_KINDS = ("invalid_request", "invalid_config", "internal", "not_offered")


class WireError(ValueError):
    """Bytes that are not a schema-2 message of a known kind: answered, as the
    Rust server answers them, with the transport's own error reply."""


class Refusal(Exception):
    """A call the world refuses: answered with an `error` message of `kind`."""

    def __init__(self, kind: str, message: str):
        assert kind in ERROR_KINDS, kind
        super().__init__(message)
        self.kind = kind
        self.message = message


def invalid(message: str) -> Refusal:
    return Refusal("invalid_request", message)


# -- value checks (README "Value types") ------------------------------------


def _req(m: dict, key: str, path: str):
    if not isinstance(m, dict):
        raise invalid(f"{path}: expected a map, got {type(m).__name__}")
    if key not in m or m[key] is None:
        raise invalid(f"{path}: missing `{key}`")
    return m[key]


def _opt(m: dict, key: str):
    return m.get(key)


def _int(v, path: str, lo: int = 0, hi: int = 2**64 - 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise invalid(f"{path}: expected an integer in [{lo}, {hi}], got {v!r}")
    return v


def _real(v, path: str) -> float:
    # A reader takes an integer where a float is due (README).
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise invalid(f"{path}: expected a number, got {v!r}")
    return float(v)


def _text(v, path: str) -> str:
    if not isinstance(v, str):
        raise invalid(f"{path}: expected a string, got {v!r}")
    return v


def _list(v, path: str) -> list:
    if not isinstance(v, list):
        raise invalid(f"{path}: expected an array, got {type(v).__name__}")
    return v


def _reals(v, path: str, n: int | None = None) -> list[float]:
    items = _list(v, path)
    if n is not None and len(items) != n:
        raise invalid(f"{path}: expected {n} numbers, got {len(items)}")
    return [_real(x, f"{path}[{i}]") for i, x in enumerate(items)]


# -- envelopes ---------------------------------------------------------------


def decode(payload: bytes) -> tuple[str, dict, dict]:
    """(type, header, body) of one envelope; WireError when it is not one."""
    try:
        m = msgpack.unpackb(payload, raw=False)
    except Exception as e:  # msgpack raises several unrelated types
        raise WireError(f"the request is not msgpack: {e}") from None
    if not isinstance(m, dict):
        raise WireError(f"the request is a msgpack {type(m).__name__}, not an envelope map")
    if m.get("schema") != SCHEMA:
        raise WireError(f"wire schema {m.get('schema')!r} is not supported (this world speaks schema {SCHEMA})")
    kind = m.get("type")
    header = m.get("header")
    body = m.get("body")
    if not isinstance(kind, str) or not isinstance(header, dict) or not isinstance(body, dict):
        raise WireError("the envelope needs `type` (string), `header` (map) and `body` (map)")
    corr = header.get("correlation_id")
    if isinstance(corr, bool) or not isinstance(corr, int) or not 0 <= corr < 2**63:
        raise WireError(f"header.correlation_id must be an integer below 2^63, got {corr!r}")
    return kind, header, body


def encode(kind: str, request_header: dict, frame_id: str, body: dict) -> bytes:
    """The reply envelope of `kind` to the request with `request_header`."""
    header = {
        "stamp_ns": time.time_ns(),
        "frame_id": frame_id,
        "correlation_id": request_header["correlation_id"],
    }
    return msgpack.packb({"schema": SCHEMA, "type": kind, "header": header, "body": body}, use_bin_type=True)


def error_body(refusal: Refusal) -> dict:
    return {"kind": refusal.kind, "message": refusal.message}


# -- request bodies ----------------------------------------------------------


def expect(kind: str, want: str, call: str) -> None:
    if kind != want:
        raise invalid(f"`{call}` takes a {want} request, got {kind}")


def control(kind: str, body: dict, call: str) -> None:
    """A call without arguments: a `control` of this protocol version."""
    expect(kind, "control", call)
    version = _int(_req(body, "protocol", "body"), "body.protocol", hi=2**32 - 1)
    if version != PROTOCOL:
        raise invalid(f"the request speaks remote protocol version {version}, this world speaks version {PROTOCOL}")


def episode_spec(body: dict) -> dict:
    task = _text(_req(body, "task", "body"), "body.task")
    episode = _int(_req(body, "episode", "body"), "body.episode", hi=2**32 - 1)
    seed = _opt(body, "seed")
    if seed is not None:
        seed = _int(seed, "body.seed")
    return {"task": task, "episode": episode, "seed": seed}


def grasp_hint_request(body: dict) -> list[float]:
    return _reals(_req(body, "pick", "body"), "body.pick", 3)


def _positive_rate(v, path: str) -> float:
    r = _real(v, path)
    if not (math.isfinite(r) and r > 0):
        raise invalid(f"{path}: rate_hz must be positive and finite, got {r}")
    return r


def _finite_rows(rows: list, path: str, width: int | None) -> list[list[float]]:
    out = []
    for i, row in enumerate(_list(rows, path)):
        values = _reals(row, f"{path}[{i}]", width)
        bad = next((v for v in values if not math.isfinite(v)), None)
        if bad is not None:
            raise invalid(f"{path}[{i}] holds {bad}")
        out.append(values)
    return out


def _opt_positive(body: dict, key: str) -> float | None:
    """Optional gripper number `key` of `body`: positive and finite."""
    value = _opt(body, key)
    if value is None:
        return None
    value = _real(value, f"body.{key}")
    if not (math.isfinite(value) and value > 0):
        raise invalid(f"gripper: {key} must be positive and finite, got {value}")
    return value


def command(body: dict) -> dict:
    """A `command` body, checked as `Command::validate` checks it."""
    kind = _text(_req(body, "type", "body"), "body.type")
    if kind not in COMMAND_TYPES:
        raise invalid(f"body.type `{kind}` is none of {', '.join(COMMAND_TYPES)}")
    if kind == "gripper":
        action = _text(_req(body, "action", "body"), "body.action")
        if action not in ("open", "close"):
            raise invalid(f"body.action `{action}` is neither open nor close")
        limit = _opt_positive(body, "force_limit_n")
        opening = _opt_positive(body, "opening_m")
        if opening is not None and action == "close":
            raise invalid("gripper: opening_m is for opening, not closing")
        return {"type": kind, "action": action, "force_limit_n": limit, "opening_m": opening}
    if kind == "end_effector_deltas":
        rate = _positive_rate(_req(body, "rate_hz", "body"), "body.rate_hz")
        rows = _finite_rows(_req(body, "actions", "body"), "body.actions", 7)
        for i, row in enumerate(rows):
            if not 0.0 <= row[6] <= 1.0:
                raise invalid(f"end_effector_deltas: action {i} gripper {row[6]} is outside [0, 1]")
        return {"type": kind, "rate_hz": rate, "actions": rows}
    if kind == "joint_trajectory":
        names = [_text(n, f"body.joint_names[{i}]") for i, n in enumerate(_list(_req(body, "joint_names", "body"), "body.joint_names"))]
        dt = _real(_req(body, "dt", "body"), "body.dt")
        if not (math.isfinite(dt) and dt > 0):
            raise invalid(f"joint_trajectory: dt must be positive and finite, got {dt}")
        rows = _finite_rows(_req(body, "positions", "body"), "body.positions", len(names))
        return {"type": kind, "joint_names": names, "dt": dt, "positions": rows}
    rate = _positive_rate(_req(body, "rate_hz", "body"), "body.rate_hz")
    names = [_text(n, f"body.joint_names[{i}]") for i, n in enumerate(_list(_req(body, "joint_names", "body"), "body.joint_names"))]
    rows = _finite_rows(_req(body, "velocities", "body"), "body.velocities", len(names))
    gripper = _reals(_req(body, "gripper", "body"), "body.gripper")
    if len(gripper) != len(rows):
        raise invalid(f"joint_velocities: {len(rows)} velocity rows but {len(gripper)} gripper values")
    return {"type": kind, "rate_hz": rate, "joint_names": names, "velocities": rows, "gripper": gripper}


# -- reply bodies ------------------------------------------------------------


def pose(position, quat_xyzw) -> dict:
    return {"position": [float(v) for v in position], "orientation_xyzw": [float(v) for v in quat_xyzw]}


def robot(joint_names: list[str], positions, end_effector: dict | None) -> dict:
    out = {"joint_names": list(joint_names), "positions": [float(v) for v in positions]}
    if end_effector is not None:
        out["end_effector"] = end_effector
    return out


def camera(width: int, height: int, fx: float, fy: float, cx: float, cy: float, translation, rotation_xyzw) -> dict:
    return {
        "width": int(width),
        "height": int(height),
        "fx": float(fx),
        "fy": float(fy),
        "cx": float(cx),
        "cy": float(cy),
        "robot_from_camera_translation": [float(v) for v in translation],
        "robot_from_camera_rotation_xyzw": [float(v) for v in rotation_xyzw],
    }


def observation(rgb, depth, camera_body: dict, robot_body: dict, instruction: str, fields: dict) -> dict:
    """`rgb`: uint8 (H, W, 3) upright; `depth`: float32 (H, W) metres, or None."""
    h, w = rgb.shape[:2]
    out = {
        "rgb": {"width": int(w), "height": int(h), "data": rgb.tobytes()},
        "camera": camera_body,
        "robot": robot_body,
        "instruction": instruction,
        "fields": dict(fields),
    }
    if depth is not None:
        out["depth"] = {"width": int(w), "height": int(h), "data": depth.astype("<f4").tobytes()}
    return out
