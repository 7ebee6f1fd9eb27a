#!/usr/bin/env bash
# Regenerates every figure of the README's Results section into
# docs/results/: each run's summary.json and episodes.jsonl, and the oracle
# and C-executor tables as text. Run from the repository root after
# `cargo build --release -p pvla`; about 22 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
P="${CARGO_TARGET_DIR:-target}/release/pvla"
OUT=docs/results
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

keep() { # keep <run dir> <name>: the summary and the log, no overlays
    mkdir -p "$OUT/$2"
    cp "$1/summary.json" "$1/episodes.jsonl" "$OUT/$2/"
}
run() { # run <name> <pipeline> [args...]: the run and its printed table
    local name=$1 pipeline=$2
    shift 2
    "$P" run "$pipeline" --out "$TMP/$name" --no-overlays --quiet "$@" | tee "$TMP/$name.txt"
    keep "$TMP/$name" "$name"
    cp "$TMP/$name.txt" "$OUT/$name/table.txt"
}

# The main job with perceived grasps, and the same with the simulator's
# grasp (a debugging aid, reported beside it only).
run main examples/bridge_widowx.toml
run main_grasp_hint examples/debug/bridge_widowx_grasp_hint.toml
run random_2027 examples/bridge_widowx.toml --seed 2027
run random_4711 examples/bridge_widowx.toml --seed 4711
# The instructed suite (two or three sources and two receptacles in every
# scene, the instruction naming one of each) and its text-blind control
# (slot queries without object words).
run instructed examples/bridge_widowx_instructed.toml
run instructed_wordless examples/bridge_widowx_instructed_wordless.toml
for a in ofg_pointing ofg_attention attention_pointing attention_attention text_text; do
    run "ablation_$a" "examples/ablation/$a.toml"
done

# The shipped model's heads on held-out samples (seed 3), per task and per
# target size (examples/train/heldout.toml).
mkdir -p "$OUT/eval"
"$P" dataset generate --out data/bridge-test --n 256 --seed 3 --width 128 --height 96
{
    echo "# pvla eval examples/train/heldout.toml (data: pvla dataset generate --out data/bridge-test --n 256 --seed 3 --width 128 --height 96)"
    "$P" eval examples/train/heldout.toml
} | tee "$OUT/eval/heldout_seed3.txt"
# The same heads on instructed held-out scenes (seed 4: the named pair among
# other sources and receptacles), with the counterfactual check: the query
# names another candidate of the same image; does the readout move to it?
"$P" dataset generate --out data/instructed-test --n 128 --seed 4 --width 128 --height 96 --instructed 1.0
{
    echo "# pvla eval examples/train/heldout_instructed.toml (data: pvla dataset generate --out data/instructed-test --n 128 --seed 4 --width 128 --height 96 --instructed 1.0)"
    "$P" eval examples/train/heldout_instructed.toml
} | tee "$OUT/eval/instructed_seed4.txt"
# The same scenes with the queries in each phrasing of
# examples/phrasings/phrasings.toml: the paper's, and the held-out ones.
{
    echo "# pvla eval examples/train/heldout_phrasings.toml (data: pvla dataset generate --out data/instructed-test --n 128 --seed 4 --width 128 --height 96 --instructed 1.0)"
    "$P" eval examples/train/heldout_phrasings.toml
} | tee "$OUT/eval/phrasings_seed4.txt"

# The world, the grasp from perception and the planner executor alone: the
# pipelines with ground-truth targets (`pvla sim oracle` writes the plan's
# targets and runs them through the runner, like any run).
oracle() { # oracle <name> <pipeline> [args...]
    local name=$1 pipeline=$2
    shift 2
    "$P" sim oracle "$pipeline" --out "$TMP/oracle_$name" --no-overlays --quiet "$@" | tee "$TMP/oracle_$name.txt"
    keep "$TMP/oracle_$name" "oracle/$name"
    cp "$TMP/oracle_$name.txt" "$OUT/oracle/$name/table.txt"
}
oracle canonical examples/bridge_widowx.toml
oracle seed_7 examples/bridge_widowx.toml --seed 7 --episodes 96
oracle canonical_grasp_hint examples/debug/bridge_widowx_grasp_hint.toml
oracle instructed examples/bridge_widowx_instructed.toml
# The same with the Cartesian planner (end-effector deltas through the
# sim's controller, the executor LIBERO's Panda uses), and the main job with it.
oracle canonical_cartesian examples/bridge_widowx_cartesian.toml
run cartesian examples/bridge_widowx_cartesian.toml
# Its two grasp orientations on a validation draw (random layouts of seed 7,
# 24 per task): keep_tilt (its default) and top_down.
oracle cartesian_keep_tilt_seed7 examples/bridge_widowx_cartesian.toml --seed 7 --episodes 24
oracle cartesian_top_down_seed7 examples/debug/bridge_widowx_cartesian_top_down.toml --seed 7 --episodes 24

# The pure C executor (examples/c-plugin/cartesian_pick_place.c) against the
# widowx-sim world, on the main contract.
cc -std=c11 -O2 -shared -fPIC -I crates/execution/include \
    examples/c-plugin/cartesian_pick_place.c -o "$TMP/libcartesian.so" -lm
cat > "$TMP/c_executor.toml" <<TOML
extends = "$PWD/examples/bridge_widowx.toml"
[executor]
plugin = "$TMP/libcartesian.so"
collision = "none"
TOML
run c_executor "$TMP/c_executor.toml"

# The main job through the cuRobo bridge (examples/bridge_widowx_curobo.toml):
# the curobo-planner executor over Zenoh to the sidecar, here on its numpy
# planner double (python3 with the sidecar's packages, as .ci/run installs
# them). The same on curobo-metal is opt-in (a 5.6 GB environment):
# plugins/executors/curobo-bridge/check.sh --main, into docs/results/curobo_metal/.
"$P" robot export --out "$TMP/robot"
python3 plugins/executors/curobo-bridge/sidecar.py --robot "$TMP/robot/wx250s.yml" \
    --listen tcp/127.0.0.1:7460 --backend double > "$TMP/sidecar.out" &
SIDECAR=$!
trap 'kill "$SIDECAR" 2>/dev/null || true; rm -rf "$TMP"' EXIT
for _ in $(seq 60); do
    grep -q '^ready ' "$TMP/sidecar.out" 2>/dev/null && break
    kill -0 "$SIDECAR" 2>/dev/null || { echo "the sidecar exited"; exit 1; }
    sleep 1
done
run curobo_double examples/bridge_widowx_curobo.toml
