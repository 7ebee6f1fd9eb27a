"""What every Pointing-VLA sidecar shares: the Zenoh session, the serving
loop, the reply plumbing and the wire, schema 2.

A sidecar (a Python process serving a world, an executor or a planner to the
Rust side: plugins/worlds/libero, plugins/executors/nora,
plugins/executors/curobo-bridge) imports it by putting this folder on its
path:

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../sidecar"))
    import pvla_sidecar as sidecar

and then only says what it answers:

    sidecar.add_session_arguments(parser)          # --listen, --connect, --exit-on-stdin-close
    answer = sidecar.Answerer(handle)              # decode, call, reply; never raises
    sidecar.serve(args, args.key, CALLS, answer, ready_line)

`serve` opens a Zenoh peer session with only the given endpoints and
multicast scouting off, declares a queryable on `<key>/<call>` per call,
prints the ready line on stdout (the one line the Rust side waits for) and
serves until SIGINT, SIGTERM or, with `--exit-on-stdin-close`, the end of
stdin (a parent that pipes stdin ends the sidecar by closing it, or by
dying); then it undeclares the queryables and closes the session.

The wire (crates/transport/README.md, "MessagePack (Zenoh payloads)"): one
msgpack map per message, `{schema, type, header, body}`, string keys, RGB
bytes and f32 arrays as `bin` (f32 little-endian). Every request body is read
key by key and type-checked, so a malformed one is refused with a message
naming the key path (`body.actions[3][6]`), not with a Python traceback. The
command checks are the interface's `Command::validate`
(crates/interface/src/command.rs): a server checks again what a well-behaved
client already checked, as the Rust server does.

The reply builders take the fields of their `pvla-interface` type by the
same names, and the parsers return them: crates/interface/tests/forms.rs
checks both against the Rust types, so a field added there and not here
fails the tests. msgpack and zenoh are imported when first used, so the
module itself imports with a bare python3.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
import traceback

SCHEMA = 2
PROTOCOL = 2

COMMAND_TYPES = ("joint_trajectory", "gripper", "end_effector_deltas", "joint_velocities")
GRIPPER_ACTIONS = ("open", "close")
EXECUTOR_KINDS = ("planner", "policy")
ERROR_KINDS = ("invalid_request", "invalid_config", "internal", "not_offered")


class WireError(ValueError):
    """Bytes that are not a message of a known kind: answered, as the Rust
    server answers them, with the transport's own error reply (or, where a
    sidecar asks, with an `invalid_request` refusal)."""


class Refusal(Exception):
    """A call the server refuses: answered with an `error` message of `kind`."""

    def __init__(self, kind: str, message: str):
        assert kind in ERROR_KINDS, kind
        super().__init__(message)
        self.kind = kind
        self.message = message


def invalid(message: str) -> Refusal:
    return Refusal("invalid_request", message)


def error_body(refusal: Refusal) -> dict:
    return {"kind": refusal.kind, "message": refusal.message}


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


def _texts(v, path: str) -> list[str]:
    return [_text(n, f"{path}[{i}]") for i, n in enumerate(_list(v, path))]


# -- envelopes ---------------------------------------------------------------


def _msgpack():
    import msgpack

    return msgpack


class Envelope:
    """Schema 2's envelope, `{schema, type, header, body}`. A sidecar with a
    protocol of its own (the cuRobo bridge's planner protocol) passes an
    object with the same two methods to `Answerer`."""

    def decode(self, payload: bytes) -> tuple[str, dict, dict]:
        """(type, header, body) of one envelope; WireError when it is not one."""
        try:
            m = _msgpack().unpackb(payload, raw=False)
        except Exception as e:  # msgpack raises several unrelated types
            raise WireError(f"the request is not msgpack: {e}") from None
        if not isinstance(m, dict):
            raise WireError(f"the request is a msgpack {type(m).__name__}, not an envelope map")
        if m.get("schema") != SCHEMA:
            raise WireError(f"wire schema {m.get('schema')!r} is not supported (this sidecar speaks schema {SCHEMA})")
        kind = m.get("type")
        header = m.get("header")
        body = m.get("body")
        if not isinstance(kind, str) or not isinstance(header, dict) or not isinstance(body, dict):
            raise WireError("the envelope needs `type` (string), `header` (map) and `body` (map)")
        corr = header.get("correlation_id")
        if isinstance(corr, bool) or not isinstance(corr, int) or not 0 <= corr < 2**63:
            raise WireError(f"header.correlation_id must be an integer below 2^63, got {corr!r}")
        return kind, header, body

    def encode(self, kind: str, frame_id: str, body: dict, request_header: dict) -> bytes:
        """The reply envelope of `kind` to the request with `request_header`
        (an empty header, for a request that did not decode: id 0)."""
        header = {
            "stamp_ns": time.time_ns(),
            "frame_id": frame_id,
            "correlation_id": request_header.get("correlation_id", 0),
        }
        return _msgpack().packb({"schema": SCHEMA, "type": kind, "header": header, "body": body}, use_bin_type=True)


SCHEMA_2 = Envelope()


# -- answering a query -------------------------------------------------------


class Answerer:
    """Decodes a query, runs the sidecar's handler and replies; never raises.

    `handle(call, kind, header, body)` returns `(reply kind, frame_id,
    reply body)`, or raises `Refusal` (answered with an `error` of its kind)
    or anything else (printed, answered with an `internal` error: the model
    or the simulator failed, the sidecar keeps serving). A request that does
    not decode is answered with Zenoh's error reply, as the Rust server
    answers it, or with `undecodable="refuse"` as an `invalid_request`.

    `name`: prefixes internal errors with `<name> <call>: ` and logs every
    call, with its time, on stderr.
    """

    def __init__(self, handle, envelope=SCHEMA_2, frame_id: str = "pvla-remote", undecodable: str = "reply_err", name: str | None = None):
        assert undecodable in ("reply_err", "refuse"), undecodable
        self.handle = handle
        self.envelope = envelope
        self.frame_id = frame_id
        self.undecodable = undecodable
        self.name = name

    def __call__(self, call: str, query) -> None:
        started = time.perf_counter()
        header: dict = {}
        try:
            payload = query.payload
            if payload is None:
                raise WireError(f"`{call}` request carries no payload")
            kind, header, body = self.envelope.decode(payload.to_bytes())
        except WireError as e:
            if self.undecodable == "reply_err":
                query.reply_err(str(e).encode())
                self._log(call, f"undecodable request: {e}", started)
                return
            reply = ("error", self.frame_id, error_body(invalid(str(e))))
        else:
            reply = self._run(call, kind, header, body)
        reply_kind, frame, reply_body = reply
        query.reply(query.key_expr, self.envelope.encode(reply_kind, frame, reply_body, header))
        self._log(call, reply_body["message"] if reply_kind == "error" else reply_kind, started)

    def _run(self, call, kind, header, body):
        try:
            return self.handle(call, kind, header, body)
        except Refusal as r:
            return "error", self.frame_id, error_body(r)
        except Exception as e:
            traceback.print_exc()
            prefix = f"{self.name} {call}: " if self.name else ""
            return "error", self.frame_id, {"kind": "internal", "message": f"{prefix}{type(e).__name__}: {e}"}

    def _log(self, call: str, text: str, started: float) -> None:
        if self.name:
            print(f"{call}: {text} ({time.perf_counter() - started:.3f} s)", file=sys.stderr, flush=True)


# -- the session and the serving loop ---------------------------------------


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument(
        "--exit-on-stdin-close",
        action="store_true",
        help="stop serving when stdin ends (for a parent that pipes stdin: its exit ends the sidecar)",
    )


def check_key(key: str, prefix: str) -> str:
    """The name of `key`, which must be `<prefix><name>` with a plain name."""
    name = key[len(prefix) :] if key.startswith(prefix) else ""
    if not name or any(c in name for c in "*$?#/"):
        raise SystemExit(f"--key must be {prefix}<name> with a plain name, got {key!r}")
    return name


def open_session(listen: list[str], connect: list[str]):
    """A Zenoh peer with only these endpoints, multicast scouting off."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(config)


def _watch_stdin() -> None:
    def wait():
        while sys.stdin.buffer.read(65536):
            pass
        # A real signal, so that a main thread asleep or waiting wakes up.
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=wait, name="stdin", daemon=True).start()


def serve(args: argparse.Namespace, key: str, calls, answer, ready: str, main_thread: bool = False) -> None:
    """Serves `answer(call, query)` on `<key>/<call>` for each call until
    SIGINT, SIGTERM or (with --exit-on-stdin-close) the end of stdin.

    One query at a time: by default answered on Zenoh's callback thread
    under one lock; with `main_thread`, queued and answered on this thread
    (for a simulator whose GL context belongs to the thread that made it).
    """
    session = open_session(args.listen, args.connect)
    pending: list = []
    wake = threading.Condition()
    lock = threading.Lock()

    def on_query(call):
        if main_thread:

            def queue(query):
                with wake:
                    pending.append((call, query))
                    wake.notify()

            return queue

        def direct(query):
            with lock:
                answer(call, query)

        return direct

    queryables = []
    # SIGTERM ends the loop as Ctrl-C does: the finally below still runs.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        queryables = [session.declare_queryable(f"{key}/{call}", on_query(call)) for call in calls]
        if getattr(args, "exit_on_stdin_close", False):
            _watch_stdin()
        print(ready, flush=True)
        while True:
            if not main_thread:
                time.sleep(3600)
                continue
            with wake:
                while not pending:
                    wake.wait(1.0)
                call, query = pending.pop(0)
            answer(call, query)
            # Ends the query: Zenoh tells the requester no more replies come.
            query.drop()
    except KeyboardInterrupt:
        pass
    finally:
        # A second signal must not cut the cleanup short: an unclosed
        # session can keep the process alive at exit.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for q in queryables:
            q.undeclare()
        session.close()


# -- request bodies ----------------------------------------------------------


def expect(kind: str, want: str, call: str) -> None:
    if kind != want:
        raise invalid(f"`{call}` takes a {want} request, got {kind}")


def control(kind: str, body: dict, call: str, server: str = "sidecar") -> None:
    """A call without arguments: a `control` of this protocol version."""
    expect(kind, "control", call)
    version = _int(_req(body, "protocol", "body"), "body.protocol", hi=2**32 - 1)
    if version != PROTOCOL:
        raise invalid(f"the request speaks remote protocol version {version}, this {server} speaks version {PROTOCOL}")


def episode_spec(body: dict) -> dict:
    """An `episode_spec` body: EpisodeSpec's fields."""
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
    """A `command` body, checked as `Command::validate` checks it: its `type`
    and the fields of that command's struct."""
    kind = _text(_req(body, "type", "body"), "body.type")
    if kind not in COMMAND_TYPES:
        raise invalid(f"body.type `{kind}` is none of {', '.join(COMMAND_TYPES)}")
    if kind == "gripper":
        action = _text(_req(body, "action", "body"), "body.action")
        if action not in GRIPPER_ACTIONS:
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
        names = _texts(_req(body, "joint_names", "body"), "body.joint_names")
        dt = _real(_req(body, "dt", "body"), "body.dt")
        if not (math.isfinite(dt) and dt > 0):
            raise invalid(f"joint_trajectory: dt must be positive and finite, got {dt}")
        rows = _finite_rows(_req(body, "positions", "body"), "body.positions", len(names))
        return {"type": kind, "joint_names": names, "dt": dt, "positions": rows}
    rate = _positive_rate(_req(body, "rate_hz", "body"), "body.rate_hz")
    names = _texts(_req(body, "joint_names", "body"), "body.joint_names")
    rows = _finite_rows(_req(body, "velocities", "body"), "body.velocities", len(names))
    gripper = _reals(_req(body, "gripper", "body"), "body.gripper")
    if len(gripper) != len(rows):
        raise invalid(f"joint_velocities: {len(rows)} velocity rows but {len(gripper)} gripper values")
    return {"type": kind, "rate_hz": rate, "joint_names": names, "velocities": rows, "gripper": gripper}


# -- reply bodies: each builder takes its type's fields, by name -------------


def _floats(values) -> list[float]:
    return [float(v) for v in values]


def pose(position, orientation_xyzw) -> dict:
    return {"position": _floats(position), "orientation_xyzw": _floats(orientation_xyzw)}


def robot(joint_names: list[str], positions, end_effector: dict | None) -> dict:
    """RobotState; `end_effector` a `pose`, or None when the world does not know it."""
    out = {"joint_names": list(joint_names), "positions": _floats(positions)}
    if end_effector is not None:
        out["end_effector"] = end_effector
    return out


def camera(width: int, height: int, fx: float, fy: float, cx: float, cy: float, robot_from_camera_translation, robot_from_camera_rotation_xyzw) -> dict:
    return {
        "width": int(width),
        "height": int(height),
        "fx": float(fx),
        "fy": float(fy),
        "cx": float(cx),
        "cy": float(cy),
        "robot_from_camera_translation": _floats(robot_from_camera_translation),
        "robot_from_camera_rotation_xyzw": _floats(robot_from_camera_rotation_xyzw),
    }


def observation(rgb, depth, camera: dict, robot: dict, instruction: str, fields: dict) -> dict:
    """`rgb`: uint8 (H, W, 3) upright; `depth`: float32 (H, W) metres, or None."""
    h, w = rgb.shape[:2]
    out = {
        "rgb": {"width": int(w), "height": int(h), "data": rgb.tobytes()},
        "camera": camera,
        "robot": robot,
        "instruction": instruction,
        "fields": dict(fields),
    }
    if depth is not None:
        out["depth"] = {"width": int(w), "height": int(h), "data": depth.astype("<f4").tobytes()}
    return out


def apply_report(robot: dict, time_s: float, episode_over: bool) -> dict:
    return {"robot": robot, "time_s": float(time_s), "episode_over": bool(episode_over)}


def execute_step(commands: list[dict], done: bool, failure: dict | None = None, timings: dict | None = None, plans: list[dict] | None = None, observe_next: bool = False) -> dict:
    """An `execute_result` body; what is absent is left out, as Rust leaves it out."""
    out = {"commands": list(commands), "done": bool(done)}
    if failure is not None:
        out["failure"] = failure
    if timings is not None:
        out["timings"] = timings
    if plans:
        out["plans"] = list(plans)
    if observe_next:
        out["observe_next"] = True
    return out


def executor_description(name: str, version: str, kind: str, slots: list[dict], commands: list[str], observe_every_step: bool = False, capabilities: list[str] = ()) -> dict:
    """ExecutorDescription, for `description`'s JSON text."""
    assert kind in EXECUTOR_KINDS, kind
    return {
        "name": name,
        "version": version,
        "kind": kind,
        "slots": list(slots),
        "commands": list(commands),
        "observe_every_step": bool(observe_every_step),
        "capabilities": list(capabilities),
    }


def description(kind: str, described: dict) -> dict:
    """A `description` body: an executor's or a world's description as JSON text."""
    return {"protocol": PROTOCOL, "kind": kind, "json": json.dumps(described)}
