#!/usr/bin/env python3
"""Labelled grounding data from LIBERO scenes, in the project's data set
files (`crates/dataset`: manifest.json, samples.jsonl, rgb/, depth/, masks/),
for `pvla train`. `pvla dataset generate --world libero` runs this script in
the venv and then reads every record back through `pvla-dataset`, so a field
cannot drift from the schema the trainer reads.

    $VENV/bin/python plugins/worlds/libero/dataset.py --out DIR --n N --seed S \\
        [--suites libero_90] [--tasks K,...] [--size 128] [--instructed F] [--reworded F]

Each *layout* is one of LIBERO's own random placements of a pick-and-place
task's scene (its BDDL init regions, its samplers seeded from `--seed` and
the layout's index; never a fixed init state, which the test protocol
uses), reset and settled as the world does it (`LiberoWorld.reset`), seen by
the agentview camera at `--render` pixels and area-resampled to `--size`,
as `pvla run` resamples an observation for the embedded backbone. The
labels come from the simulator (training only; nothing here reaches an
executor):

- PICK and PLACE points exactly as `oracle.py` reads them (a solid's top
  over the middle of its footprint, a container's rim on the robot's side;
  a plate's surface, a basket's floor);
- masks from MuJoCo's segmentation render: the source, the *part* (the
  source's pixels whose surface lies within `PART_RADIUS_M` of the PICK
  point, the contact OFG is trained on), the goal (a goal object whole; a
  fixture's region as the fixture's pixels within `REGION_RADIUS_M` of the
  PLACE point);
- a trace of 8 waypoints: the source's path lifted `LIFT_M`, carried over
  the goal and lowered onto it, projected;
- distractors: the scene's other movable objects in view, each with its
  description; another source (a goal) is a candidate with the instruction
  that names it instead, for the counterfactual check.

The words decide: every layout gives its task's own sample (LIBERO's
instruction) and, with probability `--instructed`, `--extra` more on the
same image with another source and goal of the scene ("pick up the
ketchup and place it in the basket" where the task's is the alphabet
soup). A source whose plain name is not unique in the scene (two black
bowls) is named by where it is ("the black bowl on the cookie box",
"the black bowl next to the plate", "the black bowl between the plate
and the ramekin"), and with probability `--reworded` a source that is
unique is named so too. A layout whose task source is out of view, or
whose labels cannot be read (no side of a rim seen, a source not named
uniquely), is skipped and counted on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import re
import signal
import sys

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

import frames  # noqa: E402
import tasks  # noqa: E402
from oracle import layout_seed, place_point, seen_pick, target, thing_geoms, world_aabb  # noqa: E402
from world import LiberoWorld, Settle, camera_pose  # noqa: E402

SCHEMA_VERSION = 1
GENERATOR = "pvla-libero-world dataset.py 1"
WAYPOINTS = 8
# The part OFG is trained on: the source's surface this close to the PICK point.
PART_RADIUS_M = 0.025
# A goal that is a fixture's region: the fixture's pixels this close (xy) to the PLACE point.
REGION_RADIUS_M = 0.06
# The trace's lift and carry height above the higher of pick and place: the
# first of these whose path the camera sees whole (a far object lifted high
# leaves the top of the image).
LIFTS_M = (0.12, 0.08, 0.05, 0.03)
# Fewer visible pixels (at the render size) than this: not in view.
MIN_PIXELS = 20
# Relations between objects: "next to" within this (footprint edge to edge,
# xy), "between" within this of the line joining the two, inside its middle.
NEXT_TO_M = 0.06
BETWEEN_M = 0.05
# Consecutive layouts of one task: building a task's env costs about as much
# as the rest of four layouts (its render context uploads the scene's
# textures, a second in software), and each worker draws a block at a time.
TASK_BLOCK = 4
# MuJoCo's segmentation render labels a geom's pixels with (object type, id); 5 is mjOBJ_GEOM.
MJ_OBJ_GEOM = 5


def category_of(instance: str, task: tasks.Task) -> str:
    return task.objects.get(instance) or task.fixtures.get(instance) or instance


class Pairings:
    """What may be moved onto what in an instruction the tasks do not give:
    a source of a category some pick-and-place task of the catalogue picks,
    onto an object of a category some task places on or in (a plate, a
    basket, a tray), with that task's preposition; never one object on
    another of its kind (LIBERO-90 stacks bowls in its own tasks only). A
    goal category only ever given one source category takes only that one."""

    def __init__(self, catalogue: dict):
        self.sources: set[str] = set()
        self.goals: dict[str, str] = {}
        given: dict[str, set[str]] = {}
        for task in catalogue.values():
            if task.pick_place:
                pred, source, goal = task.goal[0]
                self.sources.add(task.objects[source])
                # A goal object, or an object's region ("basket_1_contain_region").
                owner = tasks.owner_of(goal, task.objects)
                if owner is not None:
                    self.goals.setdefault(task.objects[owner], "in" if pred == "in" else "on")
                    given.setdefault(task.objects[owner], set()).add(task.objects[source])
        self.only = {g: next(iter(s)) for g, s in given.items() if len(s) == 1}

    def fits(self, source_category: str, goal_category: str) -> bool:
        if source_category not in self.sources or goal_category not in self.goals:
            return False
        if source_category == goal_category:
            # A stack (a bowl on a bowl): the tasks' own, never an extra.
            return False
        return self.only.get(goal_category, source_category) == source_category


class Scene:
    """What one settled layout shows: the segmentation, and per movable
    object its mask, 3D footprint and the things it touches."""

    def __init__(self, world: LiberoWorld, observation: dict, task: tasks.Task):
        self.world = world
        self.observation = observation
        self.task = task
        env = world.episode.env
        self.env = env
        sim = env.env.sim
        model = sim.model
        h, w = observation["depth"].shape
        seg = sim.render(camera_name=world.camera, width=w, height=h, segmentation=True)
        seg = np.ascontiguousarray(seg[::-1])  # OpenGL rows run bottom-up
        geom_of_pixel = np.where(seg[..., 0] == MJ_OBJ_GEOM, seg[..., 1], -1)
        self.masks: dict[str, np.ndarray] = {}
        self.geoms: dict[str, set[int]] = {}
        self.boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name in list(env.env.objects_dict) + list(env.env.fixtures_dict):
            _, geoms = thing_geoms(env, name)
            self.geoms[name] = geoms
            self.masks[name] = np.isin(geom_of_pixel, list(geoms))
            self.boxes[name] = world_aabb(sim, geoms)
        self.movable = [n for n in env.env.objects_dict if self.masks[n].sum() >= MIN_PIXELS]
        # Every pixel's depth-lifted point (world frame; NaN without a
        # reading), shared by the layout's samples.
        depth = observation["depth"].astype(np.float64)
        rows, cols = np.mgrid[0:h, 0:w]
        self.points = frames.lift_pixels(depth, rows, cols, observation["camera"], camera_pose(sim, world.camera))
        self.points[depth <= 0] = np.nan
        # Contacts between things: who rests on whom.
        owner_of_geom = {g: n for n, gs in self.geoms.items() for g in gs}
        self.touching: dict[str, set[str]] = {n: set() for n in self.geoms}
        for i in range(sim.data.ncon):
            c = sim.data.contact[i]
            a, b = owner_of_geom.get(int(c.geom1)), owner_of_geom.get(int(c.geom2))
            if a and b and a != b:
                self.touching[a].add(b)
                self.touching[b].add(a)

    def plain_name(self, name: str) -> str:
        return tasks.describe_thing(name, self.task.objects, self.task.fixtures)

    def twins(self, name: str) -> list[str]:
        cat = category_of(name, self.task)
        return [n for n in self.env.env.objects_dict if n != name and category_of(n, self.task) == cat]

    def _centre(self, name: str) -> np.ndarray:
        lo, hi = self.boxes[name]
        return (lo[:2] + hi[:2]) / 2.0

    def _gap(self, a: str, b: str) -> float:
        """Edge-to-edge distance of two footprints (xy boxes), 0 when they overlap."""
        (alo, ahi), (blo, bhi) = self.boxes[a], self.boxes[b]
        d = np.maximum(0.0, np.maximum(alo[:2] - bhi[:2], blo[:2] - ahi[:2]))
        return float(np.linalg.norm(d))

    def relations(self, name: str, exclude: str | None) -> list[tuple[str, set[str]]]:
        """Relational phrases true of `name`, each with the set of its
        same-category objects it is also true of (a phrase names it only
        when that set is empty); none refers to `exclude` (the goal: "the
        ketchup next to the bowl" is not moved onto that bowl)."""
        others = [
            n
            for n in self.geoms
            if n not in (name, exclude) and n not in tasks.TABLES and category_of(n, self.task) not in tasks.TABLES
        ]
        out = []

        def holds_on(x: str, y: str) -> bool:
            return y in self.touching[x] and self.boxes[x][0][2] > self.boxes[y][0][2] + 0.01 and not holds_in(x, y)

        def holds_in(x: str, y: str) -> bool:
            # Inside a fixture (a drawer, a shelf's space): under its top,
            # within its footprint.
            (xlo, xhi), (ylo, yhi) = self.boxes[x], self.boxes[y]
            centre = (xlo[:2] + xhi[:2]) / 2.0
            return (
                y in self.geoms
                and y in self.env.env.fixtures_dict
                and y in self.touching[x]
                and bool(np.all(centre > ylo[:2]) and np.all(centre < yhi[:2]))
                and xhi[2] < yhi[2] - 0.01
            )

        def holds_next(x: str, y: str) -> bool:
            return y not in self.touching[x] and self._gap(x, y) < NEXT_TO_M

        def holds_between(x: str, y: str, z: str) -> bool:
            p, a, b = self._centre(x), self._centre(y), self._centre(z)
            ab = b - a
            t = float(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-9))
            return 0.25 < t < 0.75 and float(np.linalg.norm(a + t * ab - p)) < BETWEEN_M

        twins = self.twins(name)
        cat = category_of(name, self.task)
        for y in others:
            if category_of(y, self.task) == cat:
                continue
            noun = self.plain_name(y)
            if holds_in(name, y):
                out.append((f"in {noun}", {t for t in twins if holds_in(t, y)}))
            elif holds_on(name, y):
                out.append((f"on {noun}", {t for t in twins if holds_on(t, y)}))
            elif holds_next(name, y):
                out.append((f"next to {noun}", {t for t in twins if holds_next(t, y)}))
        movable_others = [y for y in self.movable if y not in (name, exclude) and category_of(y, self.task) != cat]
        for i, y in enumerate(movable_others):
            for z in movable_others[i + 1 :]:
                if category_of(y, self.task) == category_of(z, self.task):
                    continue
                if holds_between(name, y, z):
                    phrase = f"between {self.plain_name(y)} and {self.plain_name(z)}"
                    out.append((phrase, {t for t in twins if holds_between(t, y, z)}))
        return out

    def describe(self, name: str, rng: random.Random, reworded: float, exclude: str | None = None) -> str | None:
        """A noun phrase that names `name` alone in the scene (never by
        `exclude`), or None."""
        plain = self.plain_name(name)
        unique = [p for p, also in self.relations(name, exclude) if not also]
        if self.twins(name):
            return f"{plain} {rng.choice(unique)}" if unique else None
        if unique and rng.random() < reworded:
            return f"{plain} {rng.choice(unique)}"
        return plain


def resample_area(image: np.ndarray, size: int) -> np.ndarray:
    """Box-filter an (H, W[, C]) image down by an integer factor to `size`."""
    h, w = image.shape[:2]
    f = h // size
    if f * size != h or w != h:
        raise SystemExit(f"dataset.py: --render {h} must be a multiple of --size {size}")
    shaped = image.reshape(size, f, size, f, *image.shape[2:]).astype(np.float64)
    return shaped.mean(axis=(1, 3))


def to_size(point: list[float], render: int, size: int) -> list[float]:
    """A normalized point (pixel centres at i / (n - 1)) of the render-size
    image, in the same convention at `size`."""
    out = []
    for c in point:
        x = (c * (render - 1) + 0.5) / render  # continuous, [0, 1] across the image
        out.append(float(min(1.0, max(0.0, (x * size - 0.5) / (size - 1)))))
    return out


def bbox(mask: np.ndarray) -> list[float] | None:
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    h, w = mask.shape
    return [float(cols.min() / (w - 1)), float(rows.min() / (h - 1)), float(cols.max() / (w - 1)), float(rows.max() / (h - 1))]


class Resampler:
    """Render-size images and masks at the data set's size."""

    def __init__(self, size: int, render: int):
        self.size = size
        self.render = render

    def mask(self, mask: np.ndarray) -> np.ndarray:
        """A render-size mask at `size`: a pixel is in when half its block is."""
        return resample_area(mask.astype(np.float64), self.size) >= 0.5

    def images(self, observation: dict) -> tuple[np.ndarray, np.ndarray]:
        """The observation's RGB (8-bit) and depth (16-bit millimetres) at `size`."""
        rgb = np.clip(np.rint(resample_area(observation["rgb"], self.size)), 0, 255).astype(np.uint8)
        depth = resample_area(observation["depth"].astype(np.float64), self.size)
        return rgb, np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)


class Writer:
    """The data set's files: each sample's images and its line of
    samples.jsonl (flushed as written), the manifest last."""

    def __init__(self, out: str, resampler: Resampler):
        self.out = out
        self.resampler = resampler
        for sub in ("rgb", "depth", "masks"):
            os.makedirs(os.path.join(out, sub), exist_ok=True)
        self.samples = open(os.path.join(out, "samples.jsonl"), "w")
        self.n = 0

    def write(self, record: dict, masks: dict[str, np.ndarray], rgb: np.ndarray, depth: np.ndarray) -> None:
        stem = f"{self.n:06d}"
        files = {
            "rgb": f"rgb/{stem}.png",
            "depth": f"depth/{stem}.png",
            "source_mask": f"masks/{stem}_source.png",
            "part_mask": f"masks/{stem}_part.png",
            "goal_mask": f"masks/{stem}_goal.png",
        }
        # Samples of one layout share its image; each still has its own
        # files, as a record names its files.
        Image.fromarray(rgb, "RGB").save(os.path.join(self.out, files["rgb"]))
        Image.fromarray(depth).save(os.path.join(self.out, files["depth"]))
        for key in ("source_mask", "part_mask", "goal_mask"):
            Image.fromarray((masks[key] * 255).astype(np.uint8), "L").save(os.path.join(self.out, files[key]))
        self.samples.write(json.dumps({"id": self.n, **record, **files}) + "\n")
        self.samples.flush()
        self.n += 1

    def finish(self, seed: int, camera: dict | None, mix: dict) -> None:
        self.samples.close()
        size, render = self.resampler.size, self.resampler.render
        scale = size / render
        manifest = {
            "schema_version": SCHEMA_VERSION,
            "generator": GENERATOR,
            "seed": seed,
            "n": self.n,
            "width": size,
            "height": size,
            "camera": None
            if camera is None
            else {
                "width": size,
                "height": size,
                "fx": camera["fx"] * scale,
                "fy": camera["fy"] * scale,
                "cx": (camera["cx"] + 0.5) * scale - 0.5,
                "cy": (camera["cy"] + 0.5) * scale - 0.5,
                "robot_from_camera_translation": [float(v) for v in camera["translation"]],
                "robot_from_camera_rotation_xyzw": [float(v) for v in camera["rotation_xyzw"]],
            },
            "scene_mix": mix,
        }
        path = os.path.join(self.out, "manifest.json")
        with open(path + ".tmp", "w") as f:
            json.dump(manifest, f, indent=2)
        os.replace(path + ".tmp", path)


def trace(world: LiberoWorld, observation: dict, pick: np.ndarray, place: np.ndarray) -> list[list[float]] | None:
    """8 waypoints (normalized, render size) of the source lifted, carried
    over the goal and lowered onto it, evenly spaced along the path; None
    when no lift of LIFTS_M keeps it in view."""
    for lift in LIFTS_M:
        points = _path(world, observation, pick, place, lift)
        if points is not None:
            return points
    return None


def _path(world: LiberoWorld, observation: dict, pick: np.ndarray, place: np.ndarray, lift: float) -> list[list[float]] | None:
    top = max(pick[2], place[2]) + lift
    corners = [pick, np.array([pick[0], pick[1], top]), np.array([place[0], place[1], top]), place]
    lengths = [float(np.linalg.norm(b - a)) for a, b in zip(corners, corners[1:])]
    total = sum(lengths)
    points = []
    for k in range(WAYPOINTS):
        s = total * k / (WAYPOINTS - 1)
        for (a, b), length in zip(zip(corners, corners[1:]), lengths):
            if s <= length or b is corners[-1]:
                p = a + (b - a) * (min(s, length) / max(length, 1e-9))
                break
            s -= length
        try:
            points.append(target(world, observation, p, "trace")["point"])
        except ValueError:
            return None  # the lifted path leaves the image
    return points


def sample_labels(scene: Scene, source: str, goal: str, resampler: Resampler) -> dict | str:
    """Points, masks and trace of moving `source` to `goal` in `scene`, or
    why they cannot be read."""
    world, observation, env = scene.world, scene.observation, scene.env
    world_from_base = world.episode.world_from_base
    robot_world = world_from_base[:3, 3]
    try:
        pick = seen_pick(world, observation, env, source, robot_world)
        place_world = place_point(env, goal)
        place = target(world, observation, place_world, goal)
    except ValueError as e:
        # oracle.py's messages name the object: keep the kind of failure.
        return "no target: " + re.sub(r"`[^`]*`", "X", str(e))
    if not pick["visible"]:
        return "the source's PICK point is hidden"
    source_mask = scene.masks[source]
    points = scene.points
    pick_world = world_from_base @ np.append(pick["position"], 1.0)
    near_pick = np.linalg.norm(points - pick_world[:3], axis=-1) < PART_RADIUS_M
    part_mask = source_mask & near_pick
    owner, _ = thing_geoms(env, goal)
    goal_mask = scene.masks[owner]
    if owner != goal:
        near_place = np.linalg.norm(points[..., :2] - place_world[:2], axis=-1) < REGION_RADIUS_M
        goal_mask = goal_mask & near_place
    way = trace(world, observation, pick_world[:3], place_world)
    masks = {"source_mask": resampler.mask(source_mask), "part_mask": resampler.mask(part_mask), "goal_mask": resampler.mask(goal_mask)}
    boxes = {k: bbox(m) for k, m in masks.items()}
    if way is None:
        return "the carried path leaves the image"
    empty = [k for k, b in boxes.items() if b is None]
    if empty:
        return f"an empty {empty[0]} at the data set's size"
    size, render = resampler.size, resampler.render
    return {
        "pick_point": to_size(pick["point"], render, size),
        "place_point": to_size(place["point"], render, size),
        "source_bbox": boxes["source_mask"],
        "part_bbox": boxes["part_mask"],
        "goal_bbox": boxes["goal_mask"],
        "trace": [to_size(p, render, size) for p in way],
        "masks": masks,
    }


TEMPLATES = (
    "pick up {source} and place it {prep} {goal}",
    "pick up {source} and put it {prep} {goal}",
    "put {source} {prep} {goal}",
)


class Generator:
    """Draws layouts and their samples; a layout's samples depend on the
    seed and its index alone (not on which worker draws it)."""

    def __init__(self, args, catalogue: dict, keys: list[str]):
        self.args = args
        self.catalogue = catalogue
        self.pairings = Pairings(catalogue)
        self.world = LiberoWorld(catalogue, args.render, args.render, args.camera, 2, Settle.from_arguments(args))
        self.resampler = Resampler(args.size, args.render)
        # A suite given `--repeat SUITE=K` has each of its tasks K times in
        # the draw: LIBERO-Spatial's ten scenes are outnumbered by LIBERO-90's
        # sixty-eight, and its two-bowl scenes are where the relations are.
        repeat = dict(args.repeat)
        order = [k for k in keys for _ in range(repeat.get(catalogue[k].suite, 1))]
        random.Random(args.seed).shuffle(order)
        self.order = order
        self.skipped: dict[str, int] = {}

    def skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1

    def layout(self, layout: int) -> dict:
        """Layout `layout`'s samples (records without ids, with their masks),
        its image, camera and what was skipped."""
        self.skipped = {}
        key = self.order[(layout // TASK_BLOCK) % len(self.order)]
        task = self.catalogue[key]
        seed = layout_seed(self.args.seed, key, layout)
        rng = random.Random(seed)
        with contextlib.redirect_stdout(sys.stderr):
            observation = self.world.reset({"task": key, "episode": 0, "seed": seed}, fast_layout=True)
        scene = Scene(self.world, observation, task)
        # The movable objects' boxes at the data set's size, for every sample's distractors.
        boxes = {d: bbox(self.resampler.mask(scene.masks[d])) for d in scene.movable}
        samples = []
        (pred, source, goal) = task.goal[0]
        pairs = [(source, goal, task.language)]
        if rng.random() < self.args.instructed:
            fitting = [
                (s, g)
                for s in scene.movable
                for g in scene.movable
                if s != g and (s, g) != (source, goal) and self.pairings.fits(category_of(s, task), category_of(g, task))
            ]
            rng.shuffle(fitting)
            pairs += [(s, g, None) for s, g in fitting[: self.args.extra]]

        def prep_for(g: str) -> str:
            if g == goal:
                return "in" if pred == "in" else "on"
            return self.pairings.goals[category_of(g, task)]

        for s, g, language in pairs:
            own = language is not None
            # LIBERO's own instruction names its source whatever the layout
            # (its init regions make "the bowl on the stove" true): kept as is.
            name = scene.plain_name(s) if own else scene.describe(s, rng, self.args.reworded, exclude=g)
            if name is None:
                self.skip("a source with a twin and no relation that names it alone")
                continue
            goal_name = tasks.describe_thing(g, task.objects, task.fixtures)
            if not own and g in task.objects and scene.twins(g):
                goal_name = scene.describe(g, rng, 0.0, exclude=s)
                if goal_name is None:
                    self.skip("a goal with a twin and no relation that names it alone")
                    continue
            if not own:
                template = rng.choice(TEMPLATES)
                language = template.format(source=name, prep=prep_for(g), goal=goal_name)

                def naming(src: str, dst: str, dst_prep: str, template=template) -> str:
                    return template.format(source=src, prep=dst_prep, goal=dst)
            else:
                # LIBERO's own words, another object named in place of one of
                # them where they name it as we do; the first template otherwise.
                def naming(src: str, dst: str, dst_prep: str, language=language, name=name, goal_name=goal_name) -> str:
                    if src != name and name in language and not scene.twins(s):
                        return language.replace(name, src, 1)
                    if src == name and goal_name in language and dst_prep == prep_for(g):
                        return language.replace(goal_name, dst, 1)
                    return TEMPLATES[0].format(source=src, prep=dst_prep, goal=dst)

            labels = sample_labels(scene, s, g, self.resampler)
            if isinstance(labels, str):
                self.skip(labels)
                continue
            masks = labels.pop("masks")
            distractors = []
            goal_owner, _ = thing_geoms(scene.env, g)
            for d in scene.movable:
                if d in (s, g, goal_owner):
                    continue
                db = boxes[d]
                if db is None:
                    continue
                dname = scene.describe(d, rng, 0.0, exclude=g)
                entry = {"description": dname or scene.plain_name(d), "bbox": db}
                if dname is not None:
                    # A candidate: the instruction that names it instead of the
                    # source (or of the goal, where it is one the source fits).
                    as_goal = self.pairings.fits(category_of(s, task), category_of(d, task))
                    as_source = self.pairings.fits(category_of(d, task), category_of(g, task)) or g == goal
                    if as_goal and (not as_source or rng.random() < 0.5):
                        entry["role"] = "goal"
                        entry["instruction"] = naming(name, dname, self.pairings.goals[category_of(d, task)])
                    elif as_source and category_of(d, task) in self.pairings.sources:
                        entry["role"] = "source"
                        entry["instruction"] = naming(dname, goal_name, prep_for(g))
                distractors.append(entry)
            # The contract's fields, as the evaluation's queries read them:
            # the plain names; the instruction says which one is meant.
            record = {
                "task": key,
                "instruction": language,
                "source": scene.plain_name(s),
                "goal": scene.plain_name(g) if g in task.objects else goal_name,
                **labels,
                "distractors": distractors,
            }
            samples.append((record, masks))
        rgb, depth = self.resampler.images(observation)
        return {"samples": samples, "rgb": rgb, "depth": depth, "camera": observation["camera"], "skipped": self.skipped}


GENERATOR_OF_WORKER: Generator | None = None


def _worker_init(args, keys) -> None:
    global GENERATOR_OF_WORKER
    with contextlib.redirect_stdout(sys.stderr):
        catalogue = tasks.load_catalogue([s for s in args.suites.split(",") if s])
    GENERATOR_OF_WORKER = Generator(args, catalogue, keys)


def _worker_layout(layout: int) -> dict:
    return GENERATOR_OF_WORKER.layout(layout)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--n", type=int, required=True, help="samples to write")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--suites", default="libero_90", help="comma-separated suites whose pick-and-place scenes are drawn")
    p.add_argument("--tasks", help="comma-separated task keys instead (pick-and-place ones)")
    p.add_argument("--size", type=int, default=128, help="square image side of the data set")
    p.add_argument("--render", type=int, default=256, help="square render side (the world's), a multiple of --size")
    p.add_argument("--camera", default="agentview")
    p.add_argument("--instructed", type=float, default=1.0, help="fraction of layouts that also give samples of other sources and goals")
    p.add_argument("--extra", type=int, default=3, help="how many such samples a layout gives")
    p.add_argument("--reworded", type=float, default=0.3, help="fraction of unique sources still named by a relation")
    p.add_argument(
        "--repeat",
        action="append",
        default=[],
        type=lambda v: (v.partition("=")[0], int(v.partition("=")[2])),
        metavar="SUITE=K",
        help="draw each task of SUITE K times as often (repeatable)",
    )
    p.add_argument("--workers", type=int, default=1, help="processes drawing layouts (the files do not depend on it)")
    Settle.add_arguments(p)
    args = p.parse_args()
    Settle.from_arguments(args)
    for name, f in (("--instructed", args.instructed), ("--reworded", args.reworded)):
        if not 0.0 <= f <= 1.0:
            raise SystemExit(f"dataset.py: {name} = {f} is not a fraction in [0, 1]")
    if args.n < 1 or args.extra < 0 or args.workers < 1:
        raise SystemExit("dataset.py: --n and --workers must be at least 1, --extra at least 0")
    if args.size < 2 or args.render % args.size:
        raise SystemExit(f"dataset.py: --render {args.render} must be a multiple of --size {args.size} (at least 2)")
    if os.path.exists(args.out) and os.listdir(args.out):
        raise SystemExit(f"dataset.py: {args.out} exists and is not empty")
    suites = [s for s in args.suites.split(",") if s]
    unknown = [s for s in suites if s not in tasks.SUITES]
    if unknown:
        raise SystemExit(f"dataset.py: --suites: unknown {unknown}; the suites are {', '.join(tasks.SUITES)}")
    for suite, k in args.repeat:
        if suite not in suites or k < 1:
            raise SystemExit(f"dataset.py: --repeat {suite}={k}: the suite must be one of --suites ({', '.join(suites)}) and K at least 1")
    with contextlib.redirect_stdout(sys.stderr):
        catalogue = tasks.load_catalogue(suites)
    if args.tasks:
        keys = args.tasks.split(",")
        bad = [k for k in keys if k not in catalogue or not catalogue[k].pick_place]
        if bad:
            raise SystemExit(f"dataset.py: --tasks: {bad} are not pick-and-place tasks of {', '.join(suites)}")
    else:
        keys = [k for k, t in catalogue.items() if t.pick_place]
    writer = Writer(args.out, Resampler(args.size, args.render))
    skipped: dict[str, int] = {}
    cameras = []
    layout = 0
    pool = None
    if args.workers > 1:
        import multiprocessing

        # Spawned, not forked: each worker builds its own MuJoCo and GL state.
        pool = multiprocessing.get_context("spawn").Pool(args.workers, _worker_init, (args, keys))
        draw = lambda batch: pool.map(_worker_layout, batch, chunksize=TASK_BLOCK)  # noqa: E731
    else:
        generator = Generator(args, catalogue, keys)
        draw = lambda batch: [generator.layout(i) for i in batch]  # noqa: E731
    # Stopped early (Ctrl-C, SIGTERM), the samples written are kept: the
    # manifest is written for them, and the exit status says it was cut short.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    interrupted = False
    try:
        while writer.n < args.n:
            batch = list(range(layout, layout + TASK_BLOCK * args.workers))
            for result in draw(batch):
                layout += 1
                for why, count in result["skipped"].items():
                    skipped[why] = skipped.get(why, 0) + count
                cam = result["camera"]
                cam = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in cam.items()}
                if cam not in cameras:
                    cameras.append(cam)
                for record, masks in result["samples"]:
                    if writer.n < args.n:
                        writer.write(record, masks, result["rgb"], result["depth"])
            print(f"dataset.py: {writer.n}/{args.n} samples from {layout} layouts", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if pool is not None:
            pool.terminate()
    # One camera for every image, or none: grounding works in image space,
    # and scenes of several suites were seen by several cameras.
    writer.finish(args.seed, cameras[0] if len(cameras) == 1 else None, {"instructed": args.instructed, "reworded": args.reworded})
    for why, count in sorted(skipped.items()):
        print(f"dataset.py: skipped {count}: {why}", file=sys.stderr)
    print(f"wrote {writer.n} samples from {layout} layouts to {args.out}")
    if interrupted:
        sys.exit(f"dataset.py: interrupted after {writer.n} of {args.n} samples (kept, with their manifest)")


if __name__ == "__main__":
    main()
