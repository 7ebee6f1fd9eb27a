"""Settle steps per fixed init state: how many control steps each episode of
a suite's pick-and-place tasks takes to come to rest (`Settle(10, M_S, 60)`,
the world config `settle_until_still_m_s = M_S`); a negative count is one
that ran out of steps still moving. Made the files beside it:

    $VENV/bin/python docs/results/libero/settle/count.py libero_object 0.01 > docs/results/libero/settle/libero_object.txt
"""

import collections
import contextlib
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../../../plugins/worlds/libero"))
import tasks  # noqa: E402
from world import LiberoWorld, Settle  # noqa: E402

suite, speed = sys.argv[1], float(sys.argv[2])
with contextlib.redirect_stdout(sys.stderr):
    catalogue = tasks.load_catalogue([suite])
world = LiberoWorld(catalogue, 256, 256, "agentview", 1, Settle(10, speed, 60))
for key, task in catalogue.items():
    if not task.pick_place:
        continue
    counts = []
    for episode in range(50):
        with contextlib.redirect_stdout(sys.stderr):
            world.reset({"task": key, "episode": episode, "seed": None})
        counts.append(world.episode.settle_steps if world.episode.settled else -world.episode.settle_steps)
    print(key, collections.Counter(counts), flush=True)
