#!/usr/bin/env python3
"""Writes LIBERO's ground-truth PICK / PLACE image points as a targets file
for `pvla run --targets` (an oracle run: what a perfect head would give).

    $VENV/bin/python plugins/worlds/libero/oracle.py --suite libero_object \\
        [--tasks libero_object_00,...] [--episodes 50] [--seed S] [--size 256] > targets.jsonl

Each episode is set up exactly as the world does it (`LiberoWorld.reset`:
the task's fixed init state, then the settle steps), and its targets are
read from the simulator's geometry:

- PICK: the top of the source object, where a vertical ray from above the
  middle of its footprint meets it (what a depth lookup at the right pixel
  gives). A container (a bowl: that ray meets its floor far below its top)
  is picked at its rim instead, on the side facing the robot: held there,
  the bowl is carried and released a radius beyond the pinch, away from
  the robot, so a far plate stays in the arm's reach (the camera, facing
  the robot, sees that rim's top over the bowl; where that side is out of
  the image, the nearest side turned from it, in 30-degree steps, that the
  camera sees). A PICK point the camera does not see (a rim is seen edge
  on) moves to the nearest pixel whose surface is within 1.5 cm of it.
- PLACE: where a vertical ray down the middle of the goal (or of a fixture
  region's site) meets it: a plate's surface, a basket's floor.

Each slot gets the point's robot-frame `position`, which the run uses as
the target (ground truth, where the camera may not see it: the front wall
of a basket hides the middle of its floor), and its normalized image point,
from which the runner computes the grasp with the depth image, as for a
head's point. `object` and `visible` (the rendered depth at the pixel
agrees within 1.5 cm) are for a reader of the file. Tasks that are not pick-and-place are skipped,
with the reason on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

import frames  # noqa: E402
import tasks  # noqa: E402
from world import LiberoWorld, Settle, body_tree, camera_pose  # noqa: E402

# A container's top-of-footprint ray lands this fraction of its height
# below its top or more (a bowl's floor); a solid object's top is its top.
CONTAINER_DEPTH_FRACTION = 0.4
# The rendered depth must agree with the point's within this for `visible`.
VISIBLE_TOLERANCE_M = 0.015
SOURCE = "libero ground truth (plugins/worlds/libero/oracle.py)"
MASK64 = (1 << 64) - 1
MAX_JSON_SAFE_SEED = (1 << 53) - 1


def _splitmix(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def layout_seed(seed: int, task: str, episode: int) -> int:
    """The layout seed `pvla run --seed` gives episode `episode` of `task`
    (`pvla_runner::plan::layout_seed`: SplitMix64 over the run seed, the
    task key's FNV-1a hash and the index, cut to 53 bits). A run refuses a
    file whose seeds are not its own, naming the episode."""
    h = 0xCBF29CE484222325
    for b in task.encode():
        h = ((h ^ b) * 0x100000001B3) & MASK64
    return _splitmix(_splitmix(seed ^ h) ^ episode) & MAX_JSON_SAFE_SEED


def thing_geoms(env, name: str) -> tuple[str, set[int]]:
    """The object or fixture `name` is (or owns the region `name`), and the
    ids of its geoms, visual and collision."""
    inner = env.env
    model = inner.sim.model
    things = {**inner.fixtures_dict, **inner.objects_dict}
    owner = tasks.owner_of(name, things)
    if owner is None:
        raise ValueError(f"`{name}` is neither an object, a fixture nor a region of one")
    bodies = body_tree(model, model.body_name2id(things[owner].root_body))
    return owner, {g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies}


def world_aabb(sim, geoms: set[int]) -> tuple[np.ndarray, np.ndarray]:
    model = sim.model
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = []
    for g in geoms:
        aabb = np.asarray(model.geom_aabb[g])
        local = aabb[:3] + signs * aabb[3:]
        corners.append(local @ sim.data.geom_xmat[g].reshape(3, 3).T + sim.data.geom_xpos[g])
    pts = np.concatenate(corners)
    return pts.min(axis=0), pts.max(axis=0)


def ray_down(sim, xy, z_from: float, geoms: set[int]) -> float | None:
    """Height where a vertical ray down from (xy, z_from) first meets one of
    `geoms`, or None when it meets something else first or nothing."""
    import mujoco

    hit = np.array([-1], dtype=np.int32)
    start = np.array([xy[0], xy[1], z_from], dtype=np.float64)
    distance = mujoco.mj_ray(sim.model._model, sim.data._data, start, np.array([0.0, 0.0, -1.0]), None, 1, -1, hit)
    if distance < 0 or int(hit[0]) not in geoms:
        return None
    return z_from - distance


def pick_point(env, name: str, robot_world: np.ndarray, turn_deg: float) -> tuple[np.ndarray, bool]:
    """The PICK point on `name` (module docs), and whether `name` is a
    container; a container's point is on its rim, on the side toward the
    robot's base `robot_world` turned by `turn_deg` about the vertical."""
    sim = env.env.sim
    _, geoms = thing_geoms(env, name)
    lo, hi = world_aabb(sim, geoms)
    centre = (lo[:2] + hi[:2]) / 2.0
    above = hi[2] + 0.05
    z = ray_down(sim, centre, above, geoms)
    height = hi[2] - lo[2]
    if z is not None and hi[2] - z < CONTAINER_DEPTH_FRACTION * height:
        return np.array([centre[0], centre[1], z]), False
    # A container: walk from the middle towards that side (in xy) and take
    # the highest point the ray meets on the way: the rim's top.
    a = np.radians(turn_deg)
    turn = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    toward = turn @ (robot_world[:2] - centre)
    toward /= np.linalg.norm(toward)
    radius = float(np.max(hi[:2] - lo[:2])) / 2.0
    best = None
    for r in np.linspace(0.0, radius, 60):
        xy = centre + r * toward
        zr = ray_down(sim, xy, above, geoms)
        if zr is not None and (best is None or zr > best[2] + 1e-4):
            best = np.array([xy[0], xy[1], zr])
    if best is None:
        raise ValueError(f"no ray from above meets `{name}`")
    return best, True


def place_point(env, name: str) -> np.ndarray:
    """Where a vertical ray down the middle of the goal (or of a fixture
    region's site) meets it: a plate's surface, a basket's floor."""
    sim = env.env.sim
    model = sim.model
    owner, geoms = thing_geoms(env, name)
    lo, hi = world_aabb(sim, geoms)
    centre = (lo[:2] + hi[:2]) / 2.0
    if name != owner:
        site = next((s for s in range(model.nsite) if model.site_id2name(s) == name), None)
        if site is not None:
            centre = np.asarray(sim.data.site_xpos[site][:2]).copy()
    z = ray_down(sim, centre, hi[2] + 0.05, geoms)
    if z is None:
        raise ValueError(f"the ray down the middle of `{name}` meets something else first")
    return np.array([centre[0], centre[1], z])


def project(sim, camera_name: str, camera: dict, p_world: np.ndarray) -> tuple[list[float], float]:
    """Normalized image point (u / (W - 1), v / (H - 1)) and depth of
    `p_world` in the camera the observation reports (OpenCV axes)."""
    world_from_cam = camera_pose(sim, camera_name)
    p = (frames.invert(world_from_cam) @ np.append(p_world, 1.0))[:3]
    u = camera["fx"] * p[0] / p[2] + camera["cx"]
    v = camera["fy"] * p[1] / p[2] + camera["cy"]
    return [float(u / (camera["width"] - 1)), float(v / (camera["height"] - 1))], float(p[2])


def target(world: LiberoWorld, observation: dict, p_world: np.ndarray, thing: str) -> dict:
    episode = world.episode
    p_robot = (episode.base_from_world @ np.append(p_world, 1.0))[:3]
    camera = observation["camera"]
    point, z = project(episode.env.env.sim, world.camera, camera, p_world)
    out = {"point": point, "position": [float(v) for v in p_robot], "object": thing}
    if not all(0.0 <= c <= 1.0 for c in point):
        raise ValueError(f"`{thing}` projects outside the image at {point}")
    depth = observation["depth"]
    col = round(point[0] * (camera["width"] - 1))
    row = round(point[1] * (camera["height"] - 1))
    seen = float(depth[row, col])
    # The depth image holds distance along the optical axis, as z here.
    out["visible"] = bool(seen > 0 and abs(seen - z) < VISIBLE_TOLERANCE_M)
    return out


# How far (pixels) around a hidden PICK point's projection a visible pixel of
# the surface near it is looked for.
SEEN_SEARCH_PX = 8


def seen_instead(world: LiberoWorld, observation: dict, p_world: np.ndarray, out: dict) -> dict:
    """A PICK point the camera does not see (a bowl's rim is a few
    millimetres thick and seen edge on) moved to the pixel within
    SEEN_SEARCH_PX whose depth-lifted point is nearest the target, when that
    point is within VISIBLE_TOLERANCE_M of it: what a perfect head would
    point at, and the pixel the grasp from perception then segments from.
    The position stays the ground truth."""
    camera = observation["camera"]
    sim = world.episode.env.env.sim
    world_from_cam = camera_pose(sim, world.camera)
    depth = observation["depth"]
    h, w = depth.shape
    col = round(out["point"][0] * (w - 1))
    row = round(out["point"][1] * (h - 1))
    r0, r1 = max(0, row - SEEN_SEARCH_PX), min(h, row + SEEN_SEARCH_PX + 1)
    c0, c1 = max(0, col - SEEN_SEARCH_PX), min(w, col + SEEN_SEARCH_PX + 1)
    rows, cols = np.mgrid[r0:r1, c0:c1]
    d = depth[r0:r1, c0:c1].astype(np.float64)
    points = frames.lift_pixels(d, rows, cols, camera, world_from_cam)
    gap = np.linalg.norm(points - p_world, axis=-1)
    gap[d <= 0] = np.inf
    i = np.unravel_index(int(np.argmin(gap)), gap.shape)
    if gap[i] < VISIBLE_TOLERANCE_M:
        out = dict(out)
        out["point"] = [float(cols[i] / (w - 1)), float(rows[i] / (h - 1))]
        out["visible"] = True
        out["moved_to_seen"] = True
    return out


# Turns (degrees) of the rim's side away from the robot's, in the order tried
# when the camera does not see that side.
RIM_TURNS_DEG = (0, 30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180)


def seen_pick(world: LiberoWorld, observation: dict, env, source: str, robot_world: np.ndarray) -> dict:
    """The PICK target on `source` (module docs): a container's rim point on
    the robot's side or, when the camera does not see that side (out of the
    image, hidden), the nearest side turned from it that it sees; a point
    not seen moved to the nearest seen pixel. With no side seen, the first
    one in the image, marked not visible."""
    last_error, unseen = None, None
    for turn in RIM_TURNS_DEG:
        pick, container = pick_point(env, source, robot_world, turn)
        try:
            out = target(world, observation, pick, source)
        except ValueError as e:
            last_error = e
            if not container:
                break
            continue
        if not out["visible"]:
            out = seen_instead(world, observation, pick, out)
        if out["visible"]:
            if turn:
                out["rim_turned_deg"] = turn
            return out
        unseen = unseen or out
        if not container:
            # A solid's point does not depend on the side: no other to try.
            break
    if unseen is None:
        raise last_error
    return unseen


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", required=True, choices=tasks.SUITES)
    p.add_argument("--tasks", help="comma-separated task keys (default: the suite's pick-and-place tasks)")
    p.add_argument("--episodes", type=int, default=50, help="the first N fixed init states of each task")
    p.add_argument(
        "--seed",
        type=int,
        help="randomized layouts (LIBERO's own placement samplers) as `pvla run --seed` draws them, instead of the fixed init states",
    )
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--camera", default="agentview")
    p.add_argument("--pick-slot", default="pick")
    p.add_argument("--place-slot", default="place")
    # The targets are read from the scene after the world's settle: give the
    # settle options of the pipeline's world config.
    Settle.add_arguments(p)
    args = p.parse_args()
    settle = Settle.from_arguments(args)
    with contextlib.redirect_stdout(sys.stderr):
        catalogue = tasks.load_catalogue([args.suite])
    world = LiberoWorld(catalogue, args.size, args.size, args.camera, 1, settle)
    keys = args.tasks.split(",") if args.tasks else [k for k, t in catalogue.items() if t.pick_place]
    for key in keys:
        task = catalogue.get(key)
        if task is None:
            sys.exit(f"oracle.py: no task `{key}` in {args.suite}")
        if not task.pick_place:
            print(f"oracle.py: skipping {key}: {task.skip_reason}", file=sys.stderr)
            continue
        (_, source, goal) = task.goal[0]
        for episode in range(args.episodes):
            seed = None if args.seed is None else layout_seed(args.seed, key, episode)
            with contextlib.redirect_stdout(sys.stderr):
                observation = world.reset({"task": key, "episode": episode, "seed": seed})
            env = world.episode.env
            sim = env.env.sim
            robot_world = frames.invert(world.episode.base_from_world)[:3, 3]
            try:
                pick_target = seen_pick(world, observation, env, source, robot_world)
                slots = {
                    args.pick_slot: pick_target,
                    args.place_slot: target(world, observation, place_point(env, goal), goal),
                }
            except ValueError as e:
                sys.exit(f"oracle.py: task {key} episode {episode}{'' if seed is None else f' (seed {seed})'}: {e}")
            line = {
                "task": key,
                "episode": episode,
                **({} if seed is None else {"seed": seed}),
                "source": SOURCE,
                "slots": slots,
            }
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
