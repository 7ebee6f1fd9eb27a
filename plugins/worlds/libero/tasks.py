"""The tasks this world serves: LIBERO's suites, their BDDL goals, and the
contract fields (`source`, `goal`) read from those goals.

A task key is `<suite>_<index>` with a two-digit index in LIBERO's own task
order (task order index 0, the order every published LIBERO figure uses):
`libero_spatial_00` ... `libero_spatial_09`, `libero_90_00` ... `libero_90_89`.
No `/` in a key: the runner names episode files after it.

A task is a *pick-and-place* when its BDDL goal is a single `(On a b)` or
`(In a b)` whose `a` is a movable object, and its instruction asks for
nothing else (its first word is pick, put, place or stack). Every other task
is still served (reset, apply, evaluate work; a policy needs only the
instruction), but without `source` / `goal` fields and outside the
`<suite>_pick_place` suites; `skip_reason` says why.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

# The suites served, in describe() order. libero_10 is served too: one of
# its tasks is a pick-and-place, the rest are two-step tasks (listed as such).
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")

# Step budgets per episode (control steps at 20 Hz), as openpi's LIBERO
# example runs the published protocol: the longest demonstration of the
# suite plus a margin.
MAX_STEPS = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}

PICK_PLACE_VERBS = ("pick", "put", "place", "stack")

# Object and fixture categories whose plain form (underscores to spaces)
# would not read as the instructions name them: brand and model prefixes,
# the mug LIBERO's instructions call "white", a shelf's full product name.
READABLE = {
    "akita_black_bowl": "black bowl",
    "glazed_rim_porcelain_ramekin": "ramekin",
    "chefmate_8_frypan": "frying pan",
    "new_salad_dressing": "salad dressing",
    "porcelain_mug": "white mug",
    "white_yellow_mug": "yellow and white mug",
    "red_coffee_mug": "red mug",
    "cookies": "cookie box",
    "flat_stove": "stove",
    "wooden_cabinet": "cabinet",
    "white_cabinet": "cabinet",
    "wooden_two_layer_shelf": "shelf",
    "desk_caddy": "caddy",
    "bbq_sauce": "bbq sauce",
}

TABLES = ("main_table", "kitchen_table", "living_room_table", "study_table", "floor")


def readable_category(category: str) -> str:
    return READABLE.get(category, category.replace("_", " "))


@dataclass
class Task:
    key: str
    suite: str
    index: int
    name: str
    language: str
    bddl_file: str
    init_states: object  # numpy (50, n) array, loaded on first use
    goal: list  # the parsed BDDL goal: [[predicate, arg, ...], ...]
    objects: dict  # instance -> category, movable objects
    fixtures: dict  # instance -> category
    regions: list
    max_steps: int
    # Every init predicate places its object on a table's region: LIBERO's
    # seeded placement is right after a soft reset too (world.py's reset).
    placed_on_tables: bool = False
    fields: dict = field(default_factory=dict)  # source / goal when pick-and-place
    skip_reason: str | None = None  # why it is not a pick-and-place

    @property
    def pick_place(self) -> bool:
        return self.skip_reason is None

    def bddl_goal(self) -> str:
        """The goal as the BDDL file writes it, e.g. `(On akita_black_bowl_1 plate_1)`."""
        return " ".join("(" + " ".join([p[0].capitalize(), *p[1:]]) + ")" for p in self.goal)


def _instances(group: dict) -> dict:
    """`{category: [instance, ...]}` -> `{instance: category}`."""
    return {inst: cat for cat, insts in group.items() for inst in insts}


def owner_of(name: str, things) -> str | None:
    """The thing (object or fixture instance) `name` is, or whose region it
    names (`basket_1_contain_region` -> `basket_1`); None for neither."""
    if name in things:
        return name
    return max((t for t in things if name.startswith(t + "_")), key=len, default=None)


def describe_thing(name: str, objects: dict, fixtures: dict) -> str:
    """A readable noun phrase for a BDDL goal argument: an object instance
    (`akita_black_bowl_1` -> "the black bowl"), a fixture, or a region of one
    (`basket_1_contain_region` -> "the basket", `wooden_cabinet_1_top_region`
    -> "the top drawer of the cabinet", `kitchen_table_plate_right_region`
    -> "the table to the right of the plate")."""
    if name in objects:
        return "the " + readable_category(objects[name])
    if name in fixtures:
        return "the " + readable_category(fixtures[name])
    owners = {**fixtures, **objects}
    owner = owner_of(name, owners)
    if owner is None:
        raise ValueError(f"`{name}` is neither an object, a fixture nor a region of one")
    thing = readable_category(owners[owner])
    region = name[len(owner) + 1 :]
    if owner in TABLES or owners[owner] in TABLES:
        # `<reference>_<direction>_region` on a table: a spot beside something.
        m = re.fullmatch(r"(.+)_(front|right|left|back|behind)_region", region)
        if m is None:
            raise ValueError(f"table region `{name}` is not `<object>_<direction>_region`")
        ref = "the " + readable_category(m.group(1))
        where = {
            "front": f"in front of {ref}",
            "right": f"to the right of {ref}",
            "left": f"to the left of {ref}",
        }.get(m.group(2), f"behind {ref}")
        return f"the table {where}"
    m = re.fullmatch(r"(top|middle|bottom)_region", region)
    if m is not None:
        if "cabinet" in owners[owner]:
            return f"the {m.group(1)} drawer of the {thing}"
        if "shelf" in owners[owner]:
            # LIBERO's shelf: "on the cabinet shelf" is the top layer,
            # "under the cabinet shelf" the bottom one.
            return "the shelf" if m.group(1) == "top" else "the space under the shelf"
        return f"the {thing}"
    if region == "top_side":
        return f"the top of the {thing}"
    m = re.fullmatch(r"(front|back|left|right)_contain_region", region)
    if m is not None:
        return f"the {m.group(1)} compartment of the {thing}"
    if region in ("contain_region", "cook_region", "heating_region"):
        return f"the {thing}"
    raise ValueError(f"region `{region}` of `{owner}` has no readable form")


def classify(task: Task) -> None:
    """Sets `fields` for a pick-and-place task, `skip_reason` otherwise."""
    goal = task.goal
    verb = task.language.split()[0] if task.language else ""
    if len(goal) != 1:
        task.skip_reason = f"{len(goal)} goal predicates ({task.bddl_goal()}): a multi-step task"
        return
    (pred, *args) = goal[0]
    if pred not in ("on", "in"):
        task.skip_reason = f"goal ({pred} ...) moves a fixture's part (drawer, door, knob), not an object"
        return
    if args[0] not in task.objects:
        task.skip_reason = f"`{args[0]}` is not a movable object"
        return
    if verb not in PICK_PLACE_VERBS:
        task.skip_reason = f"the instruction asks to {verb} (\"{task.language}\"), not only to pick and place"
        return
    task.fields = {
        "source": describe_thing(args[0], task.objects, task.fixtures),
        "goal": describe_thing(args[1], task.objects, task.fixtures),
    }


def load_catalogue(suites=SUITES) -> dict[str, Task]:
    """Every task of `suites`, keyed by task key, in suite then LIBERO order."""
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import bddl_utils

    registry = benchmark.get_benchmark_dict()
    bddl_root = get_libero_path("bddl_files")
    catalogue: dict[str, Task] = {}
    for suite_name in suites:
        suite = registry[suite_name]()
        for i in range(suite.get_num_tasks()):
            t = suite.get_task(i)
            path = os.path.join(bddl_root, t.problem_folder, t.bddl_file)
            parsed = bddl_utils.robosuite_parse_problem(path)
            key = f"{suite_name}_{i:02d}"
            task = Task(
                key=key,
                suite=suite_name,
                index=i,
                name=t.name,
                language=t.language,
                bddl_file=path,
                init_states=(suite, i),
                goal=[list(p) for p in parsed["goal_state"]],
                objects=_instances(parsed["objects"]),
                fixtures=_instances(parsed["fixtures"]),
                regions=list(parsed["regions"].keys()),
                max_steps=MAX_STEPS[suite_name],
                placed_on_tables=all(
                    len(p) == 3 and p[2] in parsed["regions"] and parsed["regions"][p[2]]["target"] in TABLES
                    for p in parsed["initial_state"]
                    if p[0] == "on"
                ),
            )
            classify(task)
            catalogue[key] = task
    return catalogue


def init_states(task: Task):
    """The task's fixed init states, (50, n) for the test suites."""
    if isinstance(task.init_states, tuple):
        suite, i = task.init_states
        task.init_states = suite.get_task_init_states(i)
    return task.init_states


def suites(catalogue: dict[str, Task]) -> dict[str, list[str]]:
    """`<suite>`: every task of it; `<suite>_pick_place`: its pick-and-place tasks."""
    out: dict[str, list[str]] = {}
    for t in catalogue.values():
        out.setdefault(t.suite, []).append(t.key)
        if t.pick_place:
            out.setdefault(f"{t.suite}_pick_place", []).append(t.key)
    return out
