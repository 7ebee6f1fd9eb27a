"""The planner double: a stand-in for cuRobo's motion planner, in numpy.

A *double*, not cuRobo: it takes the same calls in cuRobo's own terms
(cuboids as `pose = [x, y, z, qw, qx, qy, qz]` with full `dims`, goal
quaternions wxyz) and answers with cuRobo's status strings, so the whole
bridge (protocol, mapping, statuses, trajectory execution) is exercised
without a GPU. Its planning is deliberately simple:

- start checks: joint limits ("Start state is out of joint limits"), the
  robot's collision spheres against the cuboids ("Start state is colliding
  with world"); no self-collision check;
- IK by damped least squares on the exported robot (`robot.Robot`), from
  the start, the default configuration and seeded random restarts, keeping
  the first solution whose spheres clear the world ("IK Fail" if none);
- free space: linear interpolation in joint space from the start to the IK
  solution, else via the default configuration, each checked for collision
  at every interpolated step ("TrajOpt Fail" if both collide);
- straight line: the tool pose interpolated (lerp, slerp) every 5 mm and
  DLS IK at each step, seeded from the previous one ("TrajOpt Fail" if a
  step is unreachable or collides);
- timing: constant joint speed, as fast as `velocity_scale` times the
  joint limits (straight lines also at most `cartesian_speed`), at least
  0.5 s, sampled every `interpolation_dt` = 0.02 s.
"""

from __future__ import annotations

import math
import time

import numpy as np

from robot import Robot

SUCCESS = "Success"
IK_FAIL = "IK Fail"
TRAJOPT_FAIL = "TrajOpt Fail"
START_COLLIDING = "Start state is colliding with world"
START_OUT_OF_LIMITS = "Start state is out of joint limits"

INTERPOLATION_DT = 0.02
MIN_DURATION = 0.5
POSITION_TOLERANCE = 1e-3
ROTATION_TOLERANCE = 1e-2
CARTESIAN_STEP = 0.005


class Result:
    """What cuRobo's planner result tells: success, status, the interpolated
    plan, its dt and the solve time."""

    def __init__(self, status: str, plan: np.ndarray | None, dt: float, solve_time: float):
        self.success = status == SUCCESS
        self.status = status
        self.plan = plan
        self.interpolation_dt = dt
        self.solve_time = solve_time


def quat_wxyz_matrix(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_quat_wxyz(m: np.ndarray) -> np.ndarray:
    t = np.trace(m)
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + s * (b - a)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - s) * th) * a + math.sin(s * th) * b) / math.sin(th)


def rotation_error(current: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Axis-angle vector taking `current` to `goal` (base frame)."""
    r = goal @ current.T
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.zeros(3)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if math.sin(angle) < 1e-6:
        # Near pi: the axis from the symmetric part.
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        return angle * axis
    return angle * v / (2.0 * math.sin(angle))


class PlannerDouble:
    """cuRobo-shaped calls: `update_world`, `plan_pose`, `plan_cspace`."""

    name = "planner double (numpy; not cuRobo)"

    def __init__(self, robot: Robot, seed: int = 0):
        self.robot = robot
        self.seed = seed
        # Cuboids as (centre, rotation, half extents).
        self.cuboids: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    # -- cuRobo's calls --------------------------------------------------

    def warmup(self) -> None:
        """Exercises FK, IK and interpolation once, as cuRobo's warm-up does."""
        q = self.robot.default_position
        goal = self.robot.tool_pose(q)
        self.plan_pose(q, goal[:3, 3], matrix_quat_wxyz(goal[:3, :3]), False, 0.5, 0.1)

    def update_world(self, cuboids: list[dict]) -> None:
        """cuRobo's cuboids: `pose` [x, y, z, qw, qx, qy, qz], full `dims`."""
        self.cuboids = [
            (np.array(c["pose"][:3], dtype=float), quat_wxyz_matrix(c["pose"][3:]), 0.5 * np.array(c["dims"], dtype=float))
            for c in cuboids
        ]

    def plan_pose(self, start, position, quat_wxyz, straight: bool, velocity_scale: float, cartesian_speed: float) -> Result:
        clock = time.perf_counter()
        start = np.array(start, dtype=float)
        goal = np.eye(4)
        goal[:3, :3] = quat_wxyz_matrix(quat_wxyz)
        goal[:3, 3] = np.array(position, dtype=float)
        status = self._check_start(start)
        if status is not None:
            return Result(status, None, INTERPOLATION_DT, time.perf_counter() - clock)
        if straight:
            path = self._straight(start, goal)
            if path is None:
                return Result(TRAJOPT_FAIL, None, INTERPOLATION_DT, time.perf_counter() - clock)
            duration = max(np.linalg.norm(goal[:3, 3] - self.robot.tool_pose(start)[:3, 3]) / cartesian_speed, 0.0)
            plan = self._timed(path, velocity_scale, duration)
        else:
            q_goal = self._ik(goal, start)
            if q_goal is None:
                return Result(IK_FAIL, None, INTERPOLATION_DT, time.perf_counter() - clock)
            plan = self._connect(start, q_goal, velocity_scale)
            if plan is None:
                return Result(TRAJOPT_FAIL, None, INTERPOLATION_DT, time.perf_counter() - clock)
        return Result(SUCCESS, plan, INTERPOLATION_DT, time.perf_counter() - clock)

    def plan_cspace(self, start, goal, velocity_scale: float) -> Result:
        clock = time.perf_counter()
        start, goal = np.array(start, dtype=float), np.array(goal, dtype=float)
        status = self._check_start(start)
        if status is None and (not self._within_limits(goal) or self._colliding(goal)):
            status = IK_FAIL
        if status is not None:
            return Result(status, None, INTERPOLATION_DT, time.perf_counter() - clock)
        plan = self._connect(start, goal, velocity_scale)
        if plan is None:
            return Result(TRAJOPT_FAIL, None, INTERPOLATION_DT, time.perf_counter() - clock)
        return Result(SUCCESS, plan, INTERPOLATION_DT, time.perf_counter() - clock)

    # -- the double's planning ---------------------------------------------

    def _within_limits(self, q: np.ndarray, tolerance: float = 1e-6) -> bool:
        return bool(np.all(q >= self.robot.lower - tolerance) and np.all(q <= self.robot.upper + tolerance))

    def _clearance(self, q: np.ndarray) -> float:
        """Smallest sphere-cuboid signed distance (inf without cuboids)."""
        centers, radii = self.robot.spheres(q)
        best = math.inf
        for c, r, half in self.cuboids:
            local = (centers - c) @ r  # into the box frame
            excess = np.abs(local) - half
            outside = np.linalg.norm(np.maximum(excess, 0.0), axis=1)
            inside = np.minimum(np.max(excess, axis=1), 0.0)
            best = min(best, float(np.min(outside + inside - radii)))
        return best

    def _colliding(self, q: np.ndarray) -> bool:
        return self._clearance(q) < 0.0

    def _check_start(self, start: np.ndarray) -> str | None:
        if not self._within_limits(start):
            return START_OUT_OF_LIMITS
        if self._colliding(start):
            return START_COLLIDING
        return None

    def _dls(self, goal: np.ndarray, seed: np.ndarray, iterations: int = 150) -> np.ndarray | None:
        q = seed.copy()
        damping = 0.05
        for _ in range(iterations):
            tool, jac = self.robot.jacobian(q)
            err = np.concatenate([goal[:3, 3] - tool[:3, 3], rotation_error(tool[:3, :3], goal[:3, :3])])
            if np.linalg.norm(err[:3]) < POSITION_TOLERANCE and np.linalg.norm(err[3:]) < ROTATION_TOLERANCE:
                return q
            dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), err)
            step = np.max(np.abs(dq))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, self.robot.lower, self.robot.upper)
        return None

    def _ik(self, goal: np.ndarray, start: np.ndarray, restarts: int = 12) -> np.ndarray | None:
        rng = np.random.default_rng(self.seed)
        seeds = [start, self.robot.default_position]
        seeds += [rng.uniform(self.robot.lower, self.robot.upper) for _ in range(restarts)]
        for seed in seeds:
            q = self._dls(goal, seed)
            if q is not None and not self._colliding(q):
                return q
        return None

    def _connect(self, start: np.ndarray, goal: np.ndarray, velocity_scale: float) -> np.ndarray | None:
        for path in ([start, goal], [start, self.robot.default_position, goal]):
            plan = self._timed(path, velocity_scale, 0.0)
            if all(not self._colliding(q) for q in plan):
                return plan
        return None

    def _straight(self, start: np.ndarray, goal: np.ndarray) -> list[np.ndarray] | None:
        tool = self.robot.tool_pose(start)
        q0, q1 = matrix_quat_wxyz(tool[:3, :3]), matrix_quat_wxyz(goal[:3, :3])
        distance = np.linalg.norm(goal[:3, 3] - tool[:3, 3])
        angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))
        steps = max(1, int(math.ceil(max(distance / CARTESIAN_STEP, angle / 0.05))))
        path = [start]
        for i in range(1, steps + 1):
            s = i / steps
            pose = np.eye(4)
            pose[:3, 3] = tool[:3, 3] + s * (goal[:3, 3] - tool[:3, 3])
            pose[:3, :3] = quat_wxyz_matrix(slerp(q0, q1, s))
            q = self._dls(pose, path[-1], iterations=50)
            if q is None or self._colliding(q):
                return None
            path.append(q)
        return path

    def _timed(self, path: list[np.ndarray], velocity_scale: float, least: float) -> np.ndarray:
        """Rows every INTERPOLATION_DT along the piecewise-linear `path` at
        constant speed: as fast as the scaled joint limits allow, no shorter
        than `least` and MIN_DURATION."""
        segments = [np.abs(b - a) / (self.robot.velocity * velocity_scale) for a, b in zip(path, path[1:])]
        times = [float(np.max(s)) for s in segments]
        total = max(sum(times), least, MIN_DURATION)
        steps = max(1, int(math.ceil(total / INTERPOLATION_DT)))
        lengths = np.cumsum([0.0] + times)
        if lengths[-1] <= 0:
            return np.array([path[0]] * (steps + 1))
        rows = []
        for k in range(steps + 1):
            u = k / steps * lengths[-1]
            i = min(int(np.searchsorted(lengths, u, side="right")) - 1, len(path) - 2)
            f = 0.0 if times[i] == 0 else (u - lengths[i]) / times[i]
            rows.append(path[i] + min(max(f, 0.0), 1.0) * (path[i + 1] - path[i]))
        return np.array(rows)
