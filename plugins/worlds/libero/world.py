"""LiberoWorld: one LIBERO environment at a time behind the world calls.

The simulator is LIBERO's own (`OffScreenRenderEnv` on robosuite 1.4's
`MountedPanda` with the `OSC_POSE` controller at 20 Hz); what this file adds
is the boundary: robot-frame observations and commands, the step budget,
and the facts an evaluation rests on.

- Rendering happens only in `observe` / `reset`: the env is built with
  `use_camera_obs=False`, so `env.step` computes no image, and an
  observation renders the camera once (RGB and depth together).
- Envs are cached per task (creating one costs 2 to 14 s), and reset
  softly (`hard_reset=False`: the MuJoCo model is kept, the state reset),
  then set to the task's fixed init state, as LIBERO's evaluation does.
"""

from __future__ import annotations

import collections
import math
import os
import sys
import time

import numpy as np

import frames
import tasks as catalogue_mod

# The refusals are the shared sidecar module's (plugins/sidecar).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../sidecar"))
from pvla_sidecar import Refusal, invalid  # noqa: E402

# After an init state is set the objects are not yet resting on their
# supports: openpi's LIBERO evaluation (the published protocol) waits this
# many control steps with the arm still and the gripper open before the
# policy's first action. The world does the same inside `reset`, and
# starts its clock and step budget after them.
SETTLE_STEPS = 10
# At most this many settle steps in all when settling until still (3 s).
SETTLE_MAX_STEPS = 60


class Settle:
    """How `reset` lets the scene come to rest before the first observation.

    Always `steps` control steps with the arm still and the gripper open
    (openpi's protocol). With `until_still_m_s`, it then goes on while any
    object's free joint moves faster than that (m/s, and rad/s for its
    turning), at most `max_steps` in all: in LIBERO-Spatial's "bowl on the
    ramekin" scenes the bowl is still sliding off the ramekin after ten
    steps, and an observation taken then shows it where it will not be.
    Steps past `steps` are charged to the episode's step budget: waiting
    longer than the protocol must not buy time."""

    def __init__(self, steps: int = SETTLE_STEPS, until_still_m_s: float | None = None, max_steps: int = SETTLE_MAX_STEPS):
        if steps < 0:
            raise ValueError(f"settle steps must be at least 0, got {steps}")
        if until_still_m_s is not None and not until_still_m_s > 0.0:
            raise ValueError(f"settle until-still speed must be positive (m/s), got {until_still_m_s}")
        if max_steps < steps:
            raise ValueError(f"settle max steps ({max_steps}) must be at least its steps ({steps})")
        self.steps = steps
        self.until_still_m_s = until_still_m_s
        self.max_steps = max_steps

    @staticmethod
    def add_arguments(parser) -> None:
        """The settle's command-line options, the same for the sidecar and
        oracle.py (whose targets must be read from the scene the world
        serves)."""
        parser.add_argument("--settle-steps", type=int, default=SETTLE_STEPS, help="control steps the scene settles after a reset (openpi's 10)")
        parser.add_argument(
            "--settle-until-still", type=float, metavar="M_S", help="then settle on until every object moves slower than this (m/s, rad/s)"
        )
        parser.add_argument("--settle-max-steps", type=int, default=SETTLE_MAX_STEPS, help="at most this many settle steps in all")

    @classmethod
    def from_arguments(cls, args) -> "Settle":
        try:
            return cls(args.settle_steps, args.settle_until_still, args.settle_max_steps)
        except ValueError as e:
            raise SystemExit(f"--settle-*: {e}") from None

    def describe(self) -> str:
        if self.until_still_m_s is None:
            return f"{self.steps} steps"
        return f"{self.steps} steps, then until every object moves under {self.until_still_m_s:g} m/s (at most {self.max_steps})"

# robosuite's OSC_POSE default (controllers/config/osc_pose.json in
# robosuite 1.4.0): an action in [-1, 1] per axis becomes a goal offset of
# up to 0.05 m and 0.5 rad (axis-angle) from the current tool pose.
OSC_MAX_TRANSLATION_M = 0.05
OSC_MAX_ROTATION_RAD = 0.5

# How long a gripper command waits for the fingers: robosuite's Panda
# gripper moves its target 0.01 per physics step (0.25 per control step),
# so a full stroke is 8 control steps; then it waits until the fingers are
# still (a closed grasp stalls them on the object), at most this many steps.
GRIPPER_MAX_STEPS = 25
GRIPPER_STILL_M_S = 0.005

# A source object counts as lifted once it is this far above where it
# rested after the settle steps.
LIFTED_M = 0.03

# Depth at or beyond this fraction of the far plane is the background, not
# a reading.
FAR_FRACTION = 0.99

CONTROL_HZ = 20.0
ROBOT = "mounted_panda"


def camera_pose(sim, camera_name: str) -> np.ndarray:
    """World-from-camera of `camera_name` in OpenCV axes (x right, y down,
    z forward): MuJoCo's camera frame looks down its -z with y up."""
    cam = sim.model.camera_name2id(camera_name)
    return frames.homogeneous(sim.data.cam_xmat[cam].reshape(3, 3) @ frames.GL_TO_CV, sim.data.cam_xpos[cam].copy())


def body_tree(model, root_id: int) -> set[int]:
    """`root_id` and every body below it: an object's or fixture's bodies."""
    parents = np.asarray(model.body_parentid)
    bodies = {root_id}
    for b in range(model.nbody):
        a = b
        while a != 0 and a not in bodies:
            a = parents[a]
        if a in bodies:
            bodies.add(b)
    return bodies


class Episode:
    """What the world knows of the episode in progress."""

    def __init__(self, task, spec, env, base_from_world, source_start_z, settle_steps: int, charged_steps: int, settled: bool):
        self.task = task
        self.spec = spec
        self.env = env
        self.base_from_world = base_from_world
        self.world_from_base = frames.invert(base_from_world)
        # The settle steps taken, and those of them charged to the budget.
        self.settle_steps = settle_steps
        self.settled = settled
        self.steps = charged_steps
        self.goal_met = False
        self.evaluated = False
        self.grasped = False
        self.source_start_z = source_start_z
        self.lifted = False

    @property
    def over(self) -> bool:
        return self.goal_met or self.steps >= self.task.max_steps


class LiberoWorld:
    def __init__(self, catalogue: dict, width: int, height: int, camera: str, env_cache: int, settle: Settle | None = None):
        self.catalogue = catalogue
        self.settle = settle if settle is not None else Settle()
        self.width = width
        self.height = height
        self.camera = camera
        self.env_cache = env_cache
        self.envs: collections.OrderedDict = collections.OrderedDict()
        self.episode: Episode | None = None
        self.timings = collections.defaultdict(list)
        self.description_camera = None

    # -- environments -------------------------------------------------------

    def _env(self, task):
        """The cached env of `task`, created on first use (LRU beyond `env_cache`)."""
        if task.key in self.envs:
            self.envs.move_to_end(task.key)
            return self.envs[task.key]
        from libero.libero.envs import OffScreenRenderEnv

        while len(self.envs) >= self.env_cache:
            _, old = self.envs.popitem(last=False)
            old.close()
        started = time.perf_counter()
        env = OffScreenRenderEnv(
            bddl_file_name=task.bddl_file,
            camera_names=[self.camera],
            camera_heights=self.height,
            camera_widths=self.width,
            use_camera_obs=False,
            hard_reset=False,
            # The step budget is this world's; robosuite's horizon must not
            # end an episode first (its default is 1000 steps).
            ignore_done=True,
        )
        self.timings["create_s"].append(time.perf_counter() - started)
        self.envs[task.key] = env
        return env

    def _task(self, key: str):
        task = self.catalogue.get(key)
        if task is None:
            suites = ", ".join(
                f"{s}_00..{s}_{sum(1 for t in self.catalogue.values() if t.suite == s) - 1:02d}"
                for s in dict.fromkeys(t.suite for t in self.catalogue.values())
            )
            raise invalid(f"libero-world has no task `{key}`; task keys are <suite>_<two-digit index>: {suites}")
        return task

    def _running(self) -> Episode:
        if self.episode is None:
            raise invalid("libero-world: no episode; reset first")
        return self.episode

    # -- frames and state ---------------------------------------------------

    def _base_from_world(self, env) -> np.ndarray:
        sim = env.env.sim
        base = env.env.robots[0].robot_model.root_body
        i = sim.model.body_name2id(base)
        world_from_base = frames.homogeneous(sim.data.body_xmat[i].reshape(3, 3).copy(), sim.data.body_xpos[i].copy())
        return frames.invert(world_from_base)

    def camera_model(self, env, base_from_world) -> dict:
        """K from the camera's vertical field of view (square pixels) and
        T_r<-c from the simulator's camera pose, in OpenCV axes."""
        sim = env.env.sim
        cam = sim.model.camera_name2id(self.camera)
        fovy = math.radians(float(sim.model.cam_fovy[cam]))
        f = (self.height / 2.0) / math.tan(fovy / 2.0)
        base_from_cam = base_from_world @ camera_pose(sim, self.camera)
        # Pixel centres at integer coordinates (the project's convention,
        # u = (W - 1) x): the optical axis, at the middle of the viewport,
        # is at (W - 1) / 2. robosuite's own K writes W / 2 (pixel corners).
        return {
            "width": self.width,
            "height": self.height,
            "fx": f,
            "fy": f,
            "cx": (self.width - 1) / 2.0,
            "cy": (self.height - 1) / 2.0,
            "translation": base_from_cam[:3, 3],
            "rotation_xyzw": frames.quat_xyzw(base_from_cam[:3, :3]),
        }

    def joint_names(self, env) -> tuple[list[str], list[str]]:
        robot = env.env.robots[0]
        return list(robot.robot_joints), list(robot.gripper.joints)

    def robot_state(self, episode: Episode) -> dict:
        env = episode.env
        sim = env.env.sim
        robot = env.env.robots[0]
        arm, fingers = self.joint_names(env)
        q = [float(sim.data.qpos[i]) for i in robot._ref_joint_pos_indexes]
        g = [float(sim.data.qpos[i]) for i in robot._ref_gripper_joint_pos_indexes]
        tool = self._tool_pose(episode)
        return {
            "joint_names": arm + fingers,
            "positions": q + g,
            "end_effector": {
                "position": [float(v) for v in tool[:3, 3]],
                "orientation_xyzw": frames.quat_xyzw(tool[:3, :3]),
            },
        }

    def _tool_world(self, env) -> np.ndarray:
        """The pose the OSC controller drives (`gripper0_grip_site`), world frame."""
        sim = env.env.sim
        site = env.env.robots[0].controller.eef_name
        i = sim.model.site_name2id(site)
        return frames.homogeneous(sim.data.site_xmat[i].reshape(3, 3).copy(), sim.data.site_xpos[i].copy())

    def _tool_pose(self, episode: Episode) -> np.ndarray:
        return episode.base_from_world @ self._tool_world(episode.env)

    # -- the world calls ------------------------------------------------------

    def warm_up(self, key: str) -> None:
        """Builds the first task's env (the description's camera comes from
        it) and runs one episode reset, so the first client call finds the
        caches and numba's compiled code warm."""
        task = self._task(key)
        self.reset({"task": key, "episode": 0, "seed": None})
        env = self._env(task)
        self.description_camera = self.camera_model(env, self.episode.base_from_world)
        self.arm_joints, _ = self.joint_names(env)
        self.episode = None

    def reset(self, spec: dict, fast_layout: bool = False) -> dict:
        """Sets up the episode `spec` names and returns its first
        observation. `fast_layout` (the data set generator's): a seeded
        layout of a task whose objects all start on a table's regions comes
        from a soft reset, which places them right (the hard reset below is
        for objects on a fixture's), a second and a half sooner."""
        task = self._task(spec["task"])
        states = catalogue_mod.init_states(task)
        if spec["seed"] is None and not 0 <= spec["episode"] < len(states):
            raise invalid(
                f"libero-world: task `{task.key}` has init states 0..{len(states) - 1}, episode {spec['episode']} is out of range"
            )
        started = time.perf_counter()
        env = self._env(task)
        if spec["seed"] is not None:
            # LIBERO's own random placement in the BDDL's init regions (its
            # samplers draw from numpy's global generator).
            np.random.seed(spec["seed"] % 2**32)
            # A hard reset (the model rebuilt from its XML): LIBERO's sampler
            # for objects on a fixture's region adds the region's *world*
            # position to the fixture's, which is right only while the
            # fixture sits where the XML puts it; after a soft reset it sits
            # where the last episode placed it, and a bowl "on the stove"
            # lands beside the robot instead.
            inner = env.env
            inner.hard_reset = not (fast_layout and task.placed_on_tables)
            try:
                env.reset()
            finally:
                inner.hard_reset = False
        else:
            env.reset()
            env.set_init_state(states[spec["episode"]])
        # Fresh gripper force limits: a previous episode's force_limit_n must not leak.
        self._set_grip_force(env, None)
        settle_steps, settled = self._settle(env)
        base_from_world = self._base_from_world(env)
        source_z = None
        if task.pick_place:
            source_z = float(env.env.sim.data.body_xpos[env.env.obj_body_id[task.goal[0][1]]][2])
        charged = settle_steps - self.settle.steps
        self.episode = Episode(task, spec, env, base_from_world, source_z, settle_steps, charged, settled)
        self.timings["reset_s"].append(time.perf_counter() - started)
        return self.observe()

    def _settle(self, env) -> tuple[int, bool]:
        """Steps the still arm with the gripper open as `self.settle` says;
        returns the steps taken and whether the scene was then still."""
        hold = np.zeros(7)
        hold[6] = -1.0  # open
        for _ in range(self.settle.steps):
            env.step(hold)
        taken = self.settle.steps
        if self.settle.until_still_m_s is None:
            return taken, True
        sim = env.env.sim
        model = sim.model
        # The velocity columns of every free joint: the movable objects.
        free = [j for j in range(model.njnt) if model.jnt_type[j] == 0]
        columns = np.concatenate([np.arange(model.jnt_dofadr[j], model.jnt_dofadr[j] + 6) for j in free]) if free else None
        while True:
            if columns is None or float(np.max(np.abs(sim.data.qvel[columns]))) < self.settle.until_still_m_s:
                return taken, True
            if taken >= self.settle.max_steps:
                return taken, False
            env.step(hold)
            taken += 1

    def observe(self) -> dict:
        episode = self._running()
        env = episode.env
        sim = env.env.sim
        started = time.perf_counter()
        rgb, z = sim.render(camera_name=self.camera, width=self.width, height=self.height, depth=True)
        self.timings["render_s"].append(time.perf_counter() - started)
        # OpenGL's rows run bottom-up: flip them so row 0 is the top.
        rgb = np.ascontiguousarray(rgb[::-1])
        z = np.asarray(z[::-1], dtype=np.float64)
        extent = float(sim.model.stat.extent)
        near = float(sim.model.vis.map.znear) * extent
        far = float(sim.model.vis.map.zfar) * extent
        # The depth buffer is nonlinear in distance; this inverts OpenGL's
        # perspective mapping (robosuite's get_real_depth_map, same formula).
        depth = near / (1.0 - z * (1.0 - near / far))
        depth[depth >= FAR_FRACTION * far] = 0.0
        cam = self.camera_model(env, episode.base_from_world)
        fields = dict(episode.task.fields)
        fields["bddl_goal"] = episode.task.bddl_goal()
        return {
            "rgb": rgb,
            "depth": depth.astype(np.float32),
            "camera": cam,
            "robot": self.robot_state(episode),
            "instruction": episode.task.language,
            "fields": fields,
        }

    def apply(self, command: dict) -> dict:
        episode = self._running()
        if episode.evaluated:
            raise invalid("libero-world: the episode was evaluated; reset for the next one")
        if episode.over:
            why = "its goal is met" if episode.goal_met else f"its step budget ({episode.task.max_steps} control steps) is spent"
            raise invalid(f"libero-world: the episode is over ({why}); evaluate it")
        kind = command["type"]
        started = time.perf_counter()
        if kind == "end_effector_deltas":
            steps = self._world_deltas(episode, command["rate_hz"], command["actions"])
            self._track(episode, steps)
        elif kind == "gripper":
            self._gripper(episode, command["action"] == "close", command.get("force_limit_n"), command.get("opening_m"))
        else:
            raise invalid(
                f"libero-world accepts end_effector_deltas and gripper (LIBERO's OSC_POSE controller at {CONTROL_HZ:g} Hz), not {kind}: it runs no joint controller"
            )
        self.timings["apply_s"].append(time.perf_counter() - started)
        return {
            "robot": self.robot_state(episode),
            "time_s": episode.steps / CONTROL_HZ,
            "episode_over": episode.over,
        }

    def evaluate(self) -> dict:
        episode = self._running()
        env = episode.env
        task = episode.task
        met_now = bool(env.check_success())
        # LIBERO's protocol counts an episode a success at the first control
        # step its goal holds (the env's `done`); openpi's loop stops there.
        success = episode.goal_met or met_now
        facts = {"goal_met": success, "goal_met_at_end": met_now}
        if self.settle.until_still_m_s is not None:
            # Whether the scene came to rest before the first observation
            # (or the settle ran out of steps with something still moving).
            facts["settled"] = episode.settled
        if task.pick_place:
            facts["grasped"] = episode.grasped
            facts["lifted"] = episode.lifted
        failure = None
        if not success:
            goal = task.bddl_goal()
            if not task.pick_place:
                failure = {"stage": "other", "reason": f"LIBERO's check_success: {goal} does not hold ({task.skip_reason})"}
            elif not episode.grasped and not episode.lifted:
                failure = {"stage": "grasp", "reason": f"{task.fields['source']} was never held by both finger pads"}
            elif not episode.lifted:
                failure = {"stage": "grasp", "reason": f"{task.fields['source']} was held but never lifted {LIFTED_M * 100:.0f} cm"}
            else:
                failure = {"stage": "place", "reason": f"{task.fields['source']} was lifted, but LIBERO's check_success never saw {goal}"}
        episode.evaluated = True
        out = {"success": success, "facts": facts, "time_s": episode.steps / CONTROL_HZ}
        if failure is not None:
            out["failure"] = failure
        return out

    def collision_boxes(self) -> list[dict]:
        """One axis-aligned box (robot frame) per object and fixture, around
        its collision geoms, plus the table top: the simulator's own
        geometry, for collision avoidance only."""
        episode = self._running()
        env = episode.env.env
        sim = env.sim
        model = sim.model
        groups = [(name, obj.root_body) for name, obj in {**env.fixtures_dict, **env.objects_dict}.items()]
        boxes = []
        for name, root in groups:
            bodies = body_tree(model, model.body_name2id(root))
            box = self._geoms_box(episode, [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies])
            if box is not None:
                boxes.append({"name": name, **box})
        table = [g for g in range(model.ngeom) if (model.geom_id2name(g) or "").endswith("table_collision")]
        box = self._geoms_box(episode, table)
        if box is not None:
            boxes.append({"name": "table", **box})
        return boxes

    def _geoms_box(self, episode: Episode, geoms: list[int]) -> dict | None:
        sim = episode.env.env.sim
        model = sim.model
        corners = []
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        for g in geoms:
            if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
                continue  # a visual geom
            aabb = np.asarray(model.geom_aabb[g])  # centre, half sizes, geom frame
            local = aabb[:3] + signs * aabb[3:]
            rot = sim.data.geom_xmat[g].reshape(3, 3)
            world = local @ rot.T + sim.data.geom_xpos[g]
            base = world @ episode.base_from_world[:3, :3].T + episode.base_from_world[:3, 3]
            corners.append(base)
        if not corners:
            return None
        pts = np.concatenate(corners)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return {
            "center": [float(v) for v in (lo + hi) / 2.0],
            "half_extents": [float(v) for v in (hi - lo) / 2.0],
            "orientation_xyzw": [0.0, 0.0, 0.0, 1.0],
        }

    # -- control --------------------------------------------------------------

    def _world_deltas(self, episode: Episode, rate_hz: float, rows: list[list[float]]) -> list[tuple]:
        """The tool deltas of a chunk of robot-frame rows, one per control
        step, in the world frame the controller works in.

        Rows at another rate than 20 Hz are resampled in time: control step k
        takes the share of each row's delta that falls in its interval (rotation
        deltas add as rotation vectors, exact for the small rotations of one
        step) and the gripper target of the last row it overlaps. A step past
        the controller's range in one control step is refused, naming it,
        rather than clipped in silence."""
        deltas = []
        for row in rows:
            rotvec = frames.rotation_vector(frames.rpy_matrix(row[3], row[4], row[5]))
            deltas.append((np.array(row[:3]), rotvec, row[6]))
        n = len(deltas)
        if n == 0:
            return []
        duration = n / rate_hz
        count = max(1, round(duration * CONTROL_HZ))
        if math.isclose(rate_hz, CONTROL_HZ):
            per_step = deltas
        else:
            per_step = []
            row_s = 1.0 / rate_hz
            step_s = duration / count
            for k in range(count):
                t0, t1 = k * step_s, (k + 1) * step_s
                dp, dr, grip = np.zeros(3), np.zeros(3), deltas[0][2]
                for j, (p, r, g) in enumerate(deltas):
                    share = max(0.0, min(t1, (j + 1) * row_s) - max(t0, j * row_s)) / row_s
                    if share > 0:
                        dp += share * p
                        dr += share * r
                        grip = g
                per_step.append((dp, dr, grip))
        rot = episode.world_from_base[:3, :3]
        out = []
        for k, (dp, dr, grip) in enumerate(per_step):
            dp_w, dr_w = rot @ dp, rot @ dr
            scaled = np.concatenate([dp_w / OSC_MAX_TRANSLATION_M, dr_w / OSC_MAX_ROTATION_RAD])
            worst = int(np.argmax(np.abs(scaled)))
            if abs(scaled[worst]) > 1.0 + 1e-9:
                where = f"action {k}" if per_step is deltas else f"control step {k} (rows resampled from {rate_hz:g} Hz to {CONTROL_HZ:g} Hz)"
                limit = (
                    f"{OSC_MAX_TRANSLATION_M} m of translation per axis"
                    if worst < 3
                    else f"{OSC_MAX_ROTATION_RAD} rad of rotation (axis-angle) per axis"
                )
                raise invalid(
                    f"end_effector_deltas: {where} asks for {abs(scaled[worst]) * (OSC_MAX_TRANSLATION_M if worst < 3 else OSC_MAX_ROTATION_RAD):.4f} "
                    f"along world axis {'xyz'[worst % 3]}, past the OSC controller's {limit} in one {1000 / CONTROL_HZ:g} ms step"
                )
            out.append((dp_w, dr_w, grip))
        return out

    def _track(self, episode: Episode, steps: list[tuple]) -> None:
        """Makes the tool follow the chunk's path: one control step per
        delta, each aiming the OSC controller at the path's pose so far.

        robosuite's `OSC_POSE` takes each action as a goal offset from the
        current pose and closes only part of it in one 50 ms step (its
        impedance at the default gains: about a quarter), so actions equal
        to the deltas would move the tool a quarter as far as asked. The
        path starts at the tool's pose when the chunk arrives (a chunk
        that finds the tool lagging does not inherit the lag: the executor
        sees where the tool is and plans from there); each step's action is
        the offset from where the tool is to where the path is, clipped to
        the controller's input range."""
        env = episode.env
        path = self._tool_world(env)
        for dp, dr, grip in steps:
            if episode.over:
                break
            path = frames.homogeneous(frames.axis_angle_matrix(dr) @ path[:3, :3], path[:3, 3] + dp)
            now = self._tool_world(env)
            a = np.empty(7)
            a[:3] = np.clip((path[:3, 3] - now[:3, 3]) / OSC_MAX_TRANSLATION_M, -1.0, 1.0)
            a[3:6] = np.clip(frames.rotation_vector(path[:3, :3] @ now[:3, :3].T) / OSC_MAX_ROTATION_RAD, -1.0, 1.0)
            # Gripper: the row's target opening, 1 open .. 0 closed, is
            # robosuite's finger target -1 open .. +1 closed, which the
            # Panda gripper moves towards by the action's sign.
            a[6] = self._finger_action(env, 1.0 - 2.0 * grip)
            self._step(episode, a)

    def _step(self, episode: Episode, action: np.ndarray) -> None:
        env = episode.env
        started = time.perf_counter()
        env.step(action)
        self.timings["step_s"].append(time.perf_counter() - started)
        episode.steps += 1
        task = episode.task
        if task.pick_place:
            inner = env.env
            source = task.goal[0][1]
            if not episode.grasped and inner._check_grasp(gripper=inner.robots[0].gripper, object_geoms=inner.objects_dict[source]):
                episode.grasped = True
            z = float(inner.sim.data.body_xpos[inner.obj_body_id[source]][2])
            if z > episode.source_start_z + LIFTED_M:
                episode.lifted = True
        if env.check_success():
            episode.goal_met = True

    def _hold_action(self, episode: Episode, hold: np.ndarray, gripper: float) -> np.ndarray:
        """The OSC action that drives the tool back to `hold` (world frame)."""
        now = self._tool_world(episode.env)
        a = np.empty(7)
        a[:3] = np.clip((hold[:3, 3] - now[:3, 3]) / OSC_MAX_TRANSLATION_M, -1, 1)
        a[3:6] = np.clip(frames.rotation_vector(hold[:3, :3] @ now[:3, :3].T) / OSC_MAX_ROTATION_RAD, -1, 1)
        a[6] = gripper
        return a

    def _gripper(self, episode: Episode, close: bool, force_limit_n: float | None, opening_m: float | None = None) -> None:
        """Moves the fingers with the tool held where it is, until they stop:
        closed, fully open, or open `opening_m` apart."""
        env = episode.env
        if close:
            self._set_grip_force(env, force_limit_n)
        robot = env.env.robots[0]
        hold = self._tool_world(env)
        # Finger 2's current_action: +1 fully closed, -1 fully open.
        if close:
            target = 1.0
        elif opening_m is None:
            target = -1.0
        else:
            target = max(-1.0, 1.0 - 2.0 * opening_m / self._finger_span(env))
        for i in range(GRIPPER_MAX_STEPS):
            if episode.over:
                return
            sign = self._finger_action(env, target)
            self._step(episode, self._hold_action(episode, hold, sign))
            speed = float(np.max(np.abs(env.env.sim.data.qvel[robot._ref_gripper_joint_vel_indexes])))
            if sign == 0.0 and speed < GRIPPER_STILL_M_S:
                return

    def _finger_action(self, env, target: float) -> float:
        """The gripper action (-1, 0 or +1) that moves robosuite's finger
        target (finger 2's current_action: +1 fully closed, -1 fully open)
        towards `target`. The target moves a whole step's travel per control
        step (the gripper's speed at each substep), so it stops at the last
        step no narrower than `target` asks for."""
        robot = env.env.robots[0]
        now = float(robot.gripper.current_action[1])
        step = robot.gripper.speed * env.env.control_timestep / env.env.model_timestep
        if now > target + 1e-9:
            return -1.0
        if now + step <= target + 1e-9:
            return 1.0
        return 0.0

    def _finger_span(self, env) -> float:
        """How far apart the fingers are fully open, metres: the sum of the
        finger joints' ranges."""
        model = env.env.sim.model
        ids = [model.joint_name2id(j) for j in env.env.robots[0].gripper_joints]
        return float(sum(model.jnt_range[i][1] - model.jnt_range[i][0] for i in ids))

    def _set_grip_force(self, env, force_limit_n: float | None) -> None:
        """Caps the finger actuators' force (robosuite's Panda gripper: 20 N
        each, its model's forcerange) at `force_limit_n`; None restores it."""
        sim = env.env.sim
        robot = env.env.robots[0]
        ids = robot._ref_joint_gripper_actuator_indexes
        if not hasattr(env, "pvla_grip_force"):
            # Read once, before any command changed it: the model's own range.
            env.pvla_grip_force = np.array(sim.model.actuator_forcerange[ids]).copy()
        default = env.pvla_grip_force
        if force_limit_n is None:
            sim.model.actuator_forcerange[ids] = default
        else:
            cap = np.minimum(np.abs(default), force_limit_n)
            sim.model.actuator_forcerange[ids] = np.stack([-cap[:, 1], cap[:, 1]], axis=1)

    def describe(self, name: str, version: str) -> dict:
        cam = self.description_camera
        return {
            "name": name,
            "version": version,
            "tasks": list(self.catalogue.keys()),
            "suites": catalogue_mod.suites(self.catalogue),
            "commands": ["end_effector_deltas", "gripper"],
            "robot": ROBOT,
            "joint_names": self.arm_joints,
            "control_hz": CONTROL_HZ,
            "camera": {
                "width": cam["width"],
                "height": cam["height"],
                "fx": cam["fx"],
                "fy": cam["fy"],
                "cx": cam["cx"],
                "cy": cam["cy"],
                "robot_from_camera_translation": [float(v) for v in cam["translation"]],
                "robot_from_camera_rotation_xyzw": cam["rotation_xyzw"],
            },
            "capabilities": ["collision_boxes", "simulated"],
        }


__all__ = ["LiberoWorld", "Refusal", "Settle"]
