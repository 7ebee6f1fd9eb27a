#!/usr/bin/env python3
"""Measures what the README's cost table reports, in process (no Zenoh):
env creation, reset (soft reset + init state + settle steps + render),
one control step (physics + OSC, no rendering), one render (RGB + depth).

    $VENV/bin/python plugins/worlds/libero/bench.py [--task libero_spatial_00] [--size 256] [--steps 100]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import tasks  # noqa: E402
from world import LiberoWorld  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="libero_spatial_00")
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--resets", type=int, default=5)
    args = p.parse_args()
    suite = args.task.rsplit("_", 1)[0]
    with contextlib.redirect_stdout(sys.stderr):
        catalogue = tasks.load_catalogue([suite])
    world = LiberoWorld(catalogue, args.size, args.size, "agentview", 1)
    for i in range(args.resets):
        world.reset({"task": args.task, "episode": i, "seed": None})
    for _ in range(args.steps):
        world.apply({"type": "end_effector_deltas", "rate_hz": 20.0, "actions": [[0.0] * 6 + [1.0]]})
    for _ in range(10):
        world.observe()
    t = world.timings
    median = lambda k: statistics.median(t[k])  # noqa: E731
    print(f"{args.task} at {args.size}x{args.size}, MUJOCO_GL={os.environ['MUJOCO_GL']}:")
    print(f"  env creation        {t['create_s'][0]:.2f} s (first in the process)")
    cached = t["reset_s"][1:]  # the first one built the env
    print(f"  reset (cached env)  {statistics.median(cached) * 1000:.0f} ms median of {len(cached)} (+ one render)")
    print(f"  control step        {median('step_s') * 1000:.1f} ms median of {len(t['step_s'])} (no rendering)")
    print(f"  render RGB + depth  {median('render_s') * 1000:.0f} ms median of {len(t['render_s'])}")


if __name__ == "__main__":
    main()
