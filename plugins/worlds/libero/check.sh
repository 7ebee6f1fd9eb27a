#!/usr/bin/env bash
# Opt-in smoke test of the LIBERO world: the sidecar on tcp/127.0.0.1, driven
# by the project's own client (RemoteWorld), through every world call:
#
#   plugins/worlds/libero/check.sh
#
# It runs `cargo test -p pvla-libero-world -- --ignored --nocapture`
# (tests/remote_world.rs): the sidecar serving libero_spatial and
# libero_object; describe; reset of libero_spatial_00 #0 with its RGB-D
# observation (the table lifted from depth to its known height in the robot
# frame); observe; apply (a zero end-effector delta, 20 deltas up, gripper
# close and open); evaluate (no success right after reset); the refusals (a
# NaN delta, by the client and by the sidecar; a step past the controller's
# range; joint_trajectory; init state 50; an unknown task); collision_boxes;
# grasp_hint (not offered); a second suite's task built and reset. It prints
# the time of each call. Then the oracle path: oracle.py's ground truth for
# two init states of libero_object_00 run by `pvla run --targets`, both of
# which must succeed. Then the data set path: `pvla dataset generate --world
# libero` on six samples of a LIBERO-Spatial scene, read back and checked
# for points inside their masks.
#
# Needs the venv setup.sh builds (PVLA_LIBERO_VENV, default
# $HOME/.cache/pvla-libero/venv); without it, it says so and stops.
# How long (2 shared cores): the debug build once; then about 2 minutes.
# Not part of .ci/run: the environment is 2.2 GB.
set -euo pipefail
cd "$(dirname "$0")/../../.."
VENV="${PVLA_LIBERO_VENV:-$HOME/.cache/pvla-libero/venv}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "no LIBERO venv at $VENV: run plugins/worlds/libero/setup.sh first (or set PVLA_LIBERO_VENV)" >&2
    exit 1
fi
export PVLA_LIBERO_VENV="$VENV"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/pvla-target}"
cargo test -p pvla-libero-world --test remote_world -- --ignored --nocapture

# The oracle path end to end: oracle.py's ground truth for two init states of
# libero_object_00, `pvla run --targets` through the built-in world, the
# Cartesian planner and LIBERO's check_success(); both must succeed.
cargo build -q --release -p pvla
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$VENV/bin/python" plugins/worlds/libero/oracle.py --suite libero_object --tasks libero_object_00 --episodes 2 --settle-until-still 0.01 \
    2>/dev/null > "$work/targets.jsonl"
"$CARGO_TARGET_DIR/release/pvla" run examples/libero_object.toml --targets "$work/targets.jsonl" \
    --tasks libero_object_00 --episodes 2 --out "$work/run" --quiet --no-overlays 2>/dev/null | sed -n '/^success/,/^  episodes/p'
"$VENV/bin/python" - "$work/run/episodes.jsonl" <<'PY'
import json, sys
episodes = [json.loads(line) for line in open(sys.argv[1])]
ok = sum(1 for e in episodes if e["success"])
if ok != len(episodes) or not episodes:
    sys.exit(f"oracle smoke: {ok} of {len(episodes)} episodes succeeded, expected all")
print(f"oracle smoke: {ok}/{len(episodes)} episodes succeeded")
PY

# The data set path: `pvla dataset generate --world libero` on a few layouts
# of a LIBERO-Spatial task (two black bowls: the words say which), read back
# through pvla-dataset; every sample's PICK point must lie in its part mask
# and its PLACE point in its goal box.
"$CARGO_TARGET_DIR/release/pvla" dataset generate --world libero --out "$work/data" --n 6 --seed 3 \
    --tasks libero_spatial_01 --suites libero_spatial --settle-until-still 0.01 --instructed 1.0 2>/dev/null
"$VENV/bin/python" - "$work/data" <<'PY'
import json, os, sys
import numpy as np
from PIL import Image
d = sys.argv[1]
records = [json.loads(line) for line in open(os.path.join(d, "samples.jsonl"))]
for r in records:
    part = np.array(Image.open(os.path.join(d, r["part_mask"]))) > 0
    h, w = part.shape
    x, y = r["pick_point"]
    row, col = round(y * (h - 1)), round(x * (w - 1))
    if not part[max(0, row - 1) : row + 2, max(0, col - 1) : col + 2].any():
        sys.exit(f"dataset smoke: sample {r['id']}: the PICK point {r['pick_point']} is not in its part mask")
    x0, y0, x1, y1 = r["goal_bbox"]
    px, py = r["place_point"]
    if not (x0 - 0.02 <= px <= x1 + 0.02 and y0 - 0.02 <= py <= y1 + 0.02):
        sys.exit(f"dataset smoke: sample {r['id']}: the PLACE point {r['place_point']} is outside its goal box {r['goal_bbox']}")
    if "black bowl" not in r["instruction"]:
        sys.exit(f"dataset smoke: sample {r['id']}: {r['instruction']!r} does not name the bowl")
twins = sum(1 for r in records if any(c.get("role") == "source" and "black bowl" in c["description"] for c in r["distractors"]))
if twins == 0:
    sys.exit("dataset smoke: no sample has the other black bowl as a candidate source")
print(f"dataset smoke: {len(records)} samples, points in their masks, {twins} with the other bowl as a candidate")
PY
