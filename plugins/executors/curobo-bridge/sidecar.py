#!/usr/bin/env python3
"""The cuRobo sidecar: serves the planner protocol of pvla's planner
executor over Zenoh, planning with cuRobo v0.8's `MotionPlanner` when it is
importable, otherwise with the numpy planner double (`double.py`).

    python3 plugins/executors/curobo-bridge/sidecar.py --robot robot/wx250s.yml \
        --listen tcp/127.0.0.1:7460 [--key pvla/planner/curobo] [--backend auto|curobo|double]

`--robot` is the cuRobo robot configuration `pvla robot export` writes.
Queryables on `K/describe`, `K/set_world`, `K/plan_pose`, `K/plan_joint`;
every payload is msgpack (README.md has the wire form). Warm-up runs once,
before the first line `ready <key> <planner>` goes to stdout. The Zenoh
session is a peer with only the given endpoints and multicast scouting off.

Mapping at this boundary (the protocol speaks pvla's conventions, cuRobo
its own): quaternions xyzw -> wxyz, cuboids (centre, half extents) ->
`pose` [x, y, z, qw, qx, qy, qz] and full `dims`, one planner call per
request (one per segment of the pick-and-place), cuRobo's status string
passed through untouched.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "../../sidecar"))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

import pvla_sidecar  # noqa: E402
from pvla_sidecar import WireError, invalid  # noqa: E402
from robot import Robot  # noqa: E402

PROTOCOL = 1
INVALID_QUERY = "Invalid Query"


class PlannerEnvelope:
    """The planner protocol's envelope, `{protocol, type, body}` (README.md):
    not the wire schema's, so it stands in for `pvla_sidecar.SCHEMA_2`. A
    request that does not decode is refused as `invalid_request`."""

    def decode(self, payload: bytes) -> tuple[str, dict, object]:
        try:
            request = msgpack.unpackb(payload, raw=False)
        except Exception as e:  # msgpack raises several unrelated types
            raise WireError(f"the request is not msgpack: {e}") from None
        if not isinstance(request, dict) or request.get("protocol") != PROTOCOL:
            raise WireError(
                f"this sidecar speaks planner protocol version {PROTOCOL}, the request is {request.get('protocol') if isinstance(request, dict) else request!r}"
            )
        return request.get("type"), {}, request.get("body")

    def encode(self, kind: str, frame_id: str, body: dict, request_header: dict) -> bytes:
        return msgpack.packb({"protocol": PROTOCOL, "type": kind, "body": body}, use_bin_type=True)


# -- the boundary's conversions ---------------------------------------------


def xyzw_to_wxyz(q) -> list[float]:
    x, y, z, w = (float(v) for v in q)
    return [w, x, y, z]


def cuboid_to_curobo(box: dict) -> dict:
    """(centre, half extents, xyzw) -> cuRobo's cuboid (pose wxyz, full dims)."""
    center = _vector(box, "center", 3)
    half = _vector(box, "half_extents", 3)
    quat = _vector(box, "orientation_xyzw", 4)
    if min(half) <= 0:
        raise invalid(f"cuboid `{box.get('name')}`: half_extents {half} must be positive")
    norm = math.sqrt(sum(v * v for v in quat))
    if abs(norm - 1.0) > 1e-3:
        raise invalid(f"cuboid `{box.get('name')}`: orientation_xyzw {quat} is not a unit quaternion")
    return {"name": str(box.get("name", "")), "pose": center + xyzw_to_wxyz(quat), "dims": [2.0 * h for h in half]}


def top_down_wxyz(yaw: float) -> list[float]:
    """Rz(yaw) Ry(pi/2) (tool x-axis straight down), as wxyz."""
    h = math.sqrt(0.5)
    cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
    # (cz + sz k)(h + h j) = h cz + h cz j + h sz k + h sz (k j = -i)
    return [h * cz, -h * sz, h * cz, h * sz]


def _vector(body: dict, key: str, n: int) -> list[float]:
    v = body.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise invalid(f"`{key}` must be a list of {n} numbers, got {v!r}")
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        raise invalid(f"`{key}` must be a list of {n} numbers, got {v!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise invalid(f"`{key}` {out} is not finite")
    return out


def _positive(body: dict, key: str) -> float:
    v = body.get(key)
    if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise invalid(f"`{key}` must be a positive number, got {v!r}")
    return float(v)


# -- the backends --------------------------------------------------------------


class CuroboBackend:
    """cuRobo v0.8 (`curobo.motion_planner.MotionPlanner`), or PyPI's
    `curobo-metal`, which reimplements that API on PyTorch."""

    def __init__(self, robot_config: str, velocity_limits: np.ndarray):
        import torch
        from curobo.motion_planner import MotionPlanner, MotionPlannerCfg
        from curobo.types import DeviceCfg, GoalToolPose, JointState

        self._torch, self._goal, self._state = torch, GoalToolPose, JointState
        self.velocity_limits = np.asarray(velocity_limits, dtype=float)
        device = torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
        self.device_cfg = DeviceCfg(device)
        from robot import curobo_robot_config

        self.config = MotionPlannerCfg.create(
            curobo_robot_config(robot_config), device_cfg=self.device_cfg, use_cuda_graph=False
        )
        self.planner = MotionPlanner(self.config)
        self.tool_frame = self.planner.tool_frames[-1]
        self.joint_names = list(self.planner.joint_names)
        version = _distribution_version()
        if version.startswith("curobo-metal "):
            _curobo_metal_cold_trajopt(self.planner, version)
        self.name = f"curobo {version} on {device}"

    def warmup(self) -> None:
        self.planner.warmup(enable_graph=True)

    def update_world(self, cuboids: list[dict]) -> None:
        # v0.8's scene record (`SceneCfg`, exported as `curobo.scene.Scene`).
        from curobo.scene import Scene

        named = {f"{i}:{c['name']}": {"pose": c["pose"], "dims": c["dims"]} for i, c in enumerate(cuboids)}
        self.planner.update_world(Scene.create({"cuboid": named}))

    def _joint_state(self, q) -> object:
        t = self._torch.tensor([list(q)], dtype=self.device_cfg.dtype, device=self.device_cfg.device)
        return self._state.from_position(t, self.joint_names)

    def _result(self, result, wall_s: float, velocity_scale: float) -> tuple[str, np.ndarray | None, float, float]:
        if result is None:
            # v0.8's plan_pose returns None when IK rejects every attempt; the
            # time it spent is then only known from the outside.
            return "IK Fail", None, 0.0, wall_s
        success = bool(result.success.reshape(-1)[0].item())
        # v0.7 results carry a status string; v0.8's trajectory results say
        # success only, after IK succeeded (an IK failure is `None` above).
        status = getattr(result, "status", None)
        status = str(status) if status is not None else ("Success" if success else "TrajOpt Fail")
        if success:
            plan = result.get_interpolated_plan()
            dof = len(self.joint_names)
            rows = plan.position.reshape(-1, plan.position.shape[-2] if plan.position.ndim > 1 else 1, dof)[0]
            last = getattr(result, "interpolated_last_tstep", None)
            if last is not None:
                rows = rows[: int(last.reshape(-1)[0].item()) + 1]
            dt = getattr(result, "interpolation_dt", None) or self.planner.trajopt_solver.config.interpolation_dt
            rows = rows.cpu().numpy()
            return "Success", rows, dilated_dt(rows, float(dt), self.velocity_limits, velocity_scale), float(result.solve_time)
        return status, None, 0.0, float(result.solve_time)

    def plan_pose(self, start, position, quat_wxyz, straight, velocity_scale, cartesian_speed):
        from curobo.types import Pose

        pose = Pose.from_list(list(position) + list(quat_wxyz), self.device_cfg)
        goal = self._goal.from_poses({self.tool_frame: pose}, ordered_tool_frames=[self.tool_frame])
        # One plan_pose per segment; straight-line segments are planned as
        # free-space ones here (cuRobo's linear approach costs are not mapped).
        started = time.perf_counter()
        result = self.planner.plan_pose(goal, self._joint_state(start))
        return self._result(result, time.perf_counter() - started, velocity_scale)

    def plan_cspace(self, start, goal, velocity_scale):
        started = time.perf_counter()
        result = self.planner.plan_cspace(self._joint_state(goal), self._joint_state(start))
        return self._result(result, time.perf_counter() - started, velocity_scale)


def dilated_dt(rows: np.ndarray, dt: float, velocity_limits: np.ndarray, velocity_scale: float) -> float:
    """The row spacing that keeps every joint within `velocity_scale` times
    its velocity limit: `dt` stretched uniformly (the rows unchanged) by the
    fastest joint's excess, never shortened.

    cuRobo's plan calls take no per-request speed: it plans at the robot's
    limits, and v0.7 slowed a plan afterwards by a time-dilation factor.
    This is that retiming done at the boundary, so `velocity_scale` (the
    executor's slower carrying moves) holds with cuRobo as with the other
    planners. curobo-metal's trajectory optimization has no velocity or
    acceleration limit costs (its plans here all took 0.5 s, whatever
    their length); the same retiming bounds its joint speeds too.
    """
    if len(rows) < 2:
        return dt
    speed = np.abs(np.diff(rows, axis=0)).max(axis=0) / dt
    excess = float((speed / (velocity_limits * velocity_scale)).max())
    return dt * max(1.0, excess)


def _curobo_metal_cold_trajopt(planner, version: str) -> None:
    """curobo-metal workaround (not needed, and not applied, with cuRobo).

    curobo-metal 1.0.1's `TrajOptSolver._optimize` runs L-BFGS with
    `warm_start=True` over a shape-keyed `ExecutionCache`: every solve of the
    same shape (same seed count, horizon, dof) starts from the previous
    solve's final trajectory instead of the seeds it was given
    (`curobo_metal/optim/core.py`, `lbfgs_optimize`: `x =
    previous_solution`). That trajectory joins the previous request's start
    and goal; the first line search fails on it (projecting the new
    endpoints adds more jerk cost than any step removes), the optimizer
    stops there and the answer is the previous request's path: `TrajOpt
    Fail` for every request unlike the one before it (after the warm-up's
    waist moves, every request).
    A cache of capacity 0 keeps nothing, so each solve starts from its own
    IK or graph seeds, as cuRobo's trajectory optimization does; within one
    solve the time-optimal pass is already seeded with the first pass's
    result, so nothing is lost there.
    """
    cache = getattr(planner.trajopt_solver, "_execution_cache", None)
    if cache is None or not callable(getattr(cache, "update", None)):
        raise SystemExit(
            f"{version}: its TrajOptSolver has no `_execution_cache.update`, which the "
            "warm-start workaround needs (plugins/executors/curobo-bridge/README.md); this sidecar "
            "is checked against curobo-metal 1.0.1"
        )
    cache.update(capacity=0)


def _distribution_version() -> str:
    from importlib import metadata

    for dist in ("curobo-metal", "nvidia-curobo", "curobo"):
        try:
            return f"{dist} {metadata.version(dist)}"
        except metadata.PackageNotFoundError:
            continue
    return "(version unknown)"


class DoubleBackend:
    """The numpy planner double (see double.py): not cuRobo."""

    def __init__(self, robot: Robot):
        from double import PlannerDouble

        self.double = PlannerDouble(robot)
        self.name = PlannerDouble.name
        self.joint_names = robot.joint_names

    def warmup(self) -> None:
        self.double.warmup()

    def update_world(self, cuboids):
        self.double.update_world(cuboids)

    def _result(self, r):
        return r.status, r.plan, r.interpolation_dt, r.solve_time

    def plan_pose(self, start, position, quat_wxyz, straight, velocity_scale, cartesian_speed):
        return self._result(self.double.plan_pose(start, position, quat_wxyz, straight, velocity_scale, cartesian_speed))

    def plan_cspace(self, start, goal, velocity_scale):
        return self._result(self.double.plan_cspace(start, goal, velocity_scale))


# -- the protocol ----------------------------------------------------------------


class Bridge:
    """Maps the planner protocol onto a backend."""

    def __init__(self, robot: Robot, backend):
        self.robot = robot
        self.backend = backend
        self.world_set = False
        if list(backend.joint_names) != robot.joint_names:
            raise SystemExit(f"the planner plans joints {backend.joint_names}, the robot file has {robot.joint_names}")

    def describe(self, body: dict) -> tuple[str, dict]:
        return "description", {
            "planner": self.backend.name,
            "robot": os.path.splitext(os.path.basename(self.robot.config_path))[0],
            "joint_names": self.robot.joint_names,
            "tool_frame": self.robot.tool_frame,
        }

    def set_world(self, body: dict) -> tuple[str, dict]:
        cuboids = body.get("cuboids")
        if not isinstance(cuboids, list):
            raise invalid(f"`cuboids` must be a list, got {cuboids!r}")
        converted = [cuboid_to_curobo(c) for c in cuboids]
        self.backend.update_world(converted)
        self.world_set = True
        return "world_set", {"cuboids": len(converted)}

    def _joints(self, body: dict, key: str) -> list[float]:
        state = body.get(key)
        if not isinstance(state, dict) or state.get("joint_names") != self.robot.joint_names:
            names = state.get("joint_names") if isinstance(state, dict) else state
            raise invalid(f"`{key}` is over joints {names!r}, the robot has {self.robot.joint_names}")
        return _vector(state, "positions", self.robot.dof)

    def _plan(self, status, rows, dt, solve_time) -> tuple[str, dict]:
        trajectory = None
        if status == "Success":
            trajectory = {
                "joint_names": self.robot.joint_names,
                "dt": float(dt),
                "positions": [[float(v) for v in row] for row in rows],
            }
        return "plan", {"status": status, "trajectory": trajectory, "solve_time_s": float(solve_time)}

    def plan_pose(self, body: dict) -> tuple[str, dict]:
        start = self._joints(body, "start")
        goal = body.get("goal")
        if not isinstance(goal, dict):
            raise invalid(f"`goal` must be a map, got {goal!r}")
        position = _vector(goal, "position", 3)
        orientation = goal.get("orientation") or {}
        if orientation.get("kind") == "top_down":
            yaw = orientation.get("yaw")
            if yaw is None:
                # Free yaw: keep the start's (tool z-axis heading), as
                # pvla-motion's straight lines do.
                tool = self.robot.tool_pose(np.array(start))
                z = tool[:3, 2]
                y = tool[:3, 1]
                yaw = math.atan2(z[1], z[0]) if math.hypot(z[0], z[1]) > 1e-6 else math.atan2(-y[0], y[1])
            elif not isinstance(yaw, (int, float)) or not math.isfinite(yaw):
                raise invalid(f"goal yaw {yaw!r} is not a finite number")
            quat = top_down_wxyz(float(yaw))
        elif orientation.get("kind") == "exact":
            quat = xyzw_to_wxyz(_vector(orientation, "xyzw", 4))
        else:
            raise invalid(f"goal orientation {orientation!r} is neither top_down nor exact")
        path = body.get("path")
        if path not in ("free_space", "straight_line"):
            raise invalid(f"`path` must be free_space or straight_line, got {path!r}")
        velocity_scale = _positive(body, "velocity_scale")
        cartesian_speed = _positive(body, "cartesian_speed")
        if not self.world_set:
            return self._plan(INVALID_QUERY, None, 0.0, 0.0)
        return self._plan(*self.backend.plan_pose(start, position, quat, path == "straight_line", min(velocity_scale, 1.0), cartesian_speed))

    def plan_joint(self, body: dict) -> tuple[str, dict]:
        start = self._joints(body, "start")
        goal = self._joints(body, "goal")
        velocity_scale = _positive(body, "velocity_scale")
        if not self.world_set:
            return self._plan(INVALID_QUERY, None, 0.0, 0.0)
        return self._plan(*self.backend.plan_cspace(start, goal, min(velocity_scale, 1.0)))

    def handle(self, call: str, kind, header: dict, body) -> tuple[str, None, dict]:
        """One call of the planner protocol (the envelope's `type` is not read)."""
        if not isinstance(body, dict):
            raise invalid(f"`{call}` request body must be a map, got {body!r}")
        reply_kind, reply = getattr(self, call)(body)
        return reply_kind, None, reply


CALLS = ("describe", "set_world", "plan_pose", "plan_joint")


def make_backend(kind: str, robot: Robot, robot_config: str):
    if kind in ("auto", "curobo"):
        try:
            return CuroboBackend(robot_config, robot.velocity)
        except ImportError as e:
            if kind == "curobo":
                raise SystemExit(f"--backend curobo: cuRobo is not importable ({e})")
            print(f"cuRobo is not importable ({e}); planning with the numpy planner double", file=sys.stderr)
    return DoubleBackend(robot)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", required=True, help="cuRobo robot configuration from `pvla robot export`")
    parser.add_argument("--key", default="pvla/planner/curobo")
    parser.add_argument("--backend", choices=("auto", "curobo", "double"), default="auto")
    pvla_sidecar.add_session_arguments(parser)
    args = parser.parse_args()
    pvla_sidecar.check_key(args.key, "pvla/planner/")

    robot = Robot(args.robot)
    backend = make_backend(args.backend, robot, args.robot)
    bridge = Bridge(robot, backend)
    started = time.perf_counter()
    backend.warmup()
    warmup_s = time.perf_counter() - started

    answer = pvla_sidecar.Answerer(bridge.handle, envelope=PlannerEnvelope(), undecodable="refuse")
    pvla_sidecar.serve(args, args.key, CALLS, answer, f"ready {args.key} {backend.name} (warm-up {warmup_s:.2f} s)")


if __name__ == "__main__":
    main()
