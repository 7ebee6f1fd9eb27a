#!/usr/bin/env bash
# Opt-in: the sidecar, unchanged, against PyPI `curobo-metal` (a third-party
# reimplementation of cuRobo v0.8's planner API on PyTorch CPU/MPS), with the
# exported WidowX configuration. Builds its own venv (PyTorch wheels: about
# 5.6 GB with PyPI's CUDA-enabled torch, 4 to 6.5 minutes to download and
# install here), then
#
#   1. fk:       the exported files loaded in curobo-metal, FK against
#                pvla-motion on 200 random joint states      -> $RESULTS/fk.txt
#   2. segments: the 4 Bridge tasks' segments planned by curobo-metal
#                and by pvla-motion, the same requests       -> $RESULTS/segments.txt
#   3. with --main [pvla run args...]: the main job through the bridge
#                (examples/bridge_widowx_curobo.toml)        -> docs/results/curobo_metal/
#
#   plugins/executors/curobo-bridge/check.sh                      # 1 and 2
#   plugins/executors/curobo-bridge/check.sh --main                # and the main job (96 episodes)
#   plugins/executors/curobo-bridge/check.sh --main --episodes 6   # or a subset of it
#
# How long (2 shared CPU cores): the venv 4 to 6.5 min once; the release
# build from scratch about 35 min once; then 1 and 2 about 4 min, and with
# --main (all 96 episodes) about 9.5 min in all.
#
# Environment: CUROBO_VENV (default $HOME/.cache/pvla-curobo-venv),
# CUROBO_PORT (7460), CUROBO_RESULTS (docs/results/curobo), CUROBO_EPISODES
# (segments: oracle episodes per task, default 6). On a machine with an
# NVIDIA GPU, point CUROBO_VENV at a venv holding real cuRobo v0.8 (installed
# from NVlabs/curobo's repository) instead: the sidecar plans on cuda:0.
#
# Not part of .ci/run: the environment alone is larger than CI's budget.
set -euo pipefail
cd "$(dirname "$0")/../../.."

VENV="${CUROBO_VENV:-$HOME/.cache/pvla-curobo-venv}"
PORT="${CUROBO_PORT:-7460}"
RESULTS="${CUROBO_RESULTS:-docs/results/curobo}"
EPISODES="${CUROBO_EPISODES:-6}"
KEY="pvla/planner/curobo"
PVLA="${CARGO_TARGET_DIR:-target}/release/pvla"
EXAMPLES="${CARGO_TARGET_DIR:-target}/release/examples"
MAIN=0
if [ "${1:-}" = "--main" ]; then
    MAIN=1
    shift
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "== venv $VENV (curobo-metal, PyTorch)"
    started=$(date +%s)
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --upgrade pip
    # The CPU wheel index keeps the CUDA libraries out (about 1 GB instead
    # of 5.6 GB); where only PyPI is reachable, PyPI's torch it is.
    timeout 120 "$VENV/bin/pip" install -q torch --index-url https://download.pytorch.org/whl/cpu \
        || "$VENV/bin/pip" install -q torch
    "$VENV/bin/pip" install -q curobo-metal==1.0.1 eclipse-zenoh==1.10.2 msgpack==1.2.4 PyYAML==6.0.3
    echo "venv built in $(( $(date +%s) - started )) s, $(du -sh "$VENV" | cut -f1)"
fi
"$VENV/bin/python" -c "import curobo.motion_planner, importlib.metadata as m; print('curobo-metal', m.version('curobo-metal'))"

# `--examples` selects only examples, so the `pvla` binary ($PVLA) is built
# by its own invocation. The binaries are then run as built: a `cargo run -p
# pvla-curobo-bridge` would select other packages, unify other features and
# rebuild much of the workspace a second time.
cargo build -q --release -p pvla -p pvla-curobo-bridge --examples
cargo build -q --release -p pvla --bin pvla
mkdir -p "$RESULTS"

echo "== 1. the exported robot in curobo-metal: FK against pvla-motion"
"$EXAMPLES/fk" --python "$VENV/bin/python" --out "$RESULTS/fk.txt"

echo "== the sidecar on curobo-metal"
OUT="$(mktemp -d)"
trap 'kill "${SIDECAR:-0}" 2>/dev/null || true; rm -rf "$OUT"' EXIT
"$PVLA" robot export --out "$OUT/robot"
"$VENV/bin/python" plugins/executors/curobo-bridge/sidecar.py --robot "$OUT/robot/wx250s.yml" \
    --listen "tcp/127.0.0.1:$PORT" --key "$KEY" --backend curobo > "$OUT/sidecar.out" &
SIDECAR=$!
for _ in $(seq 600); do
    grep -q '^ready ' "$OUT/sidecar.out" 2>/dev/null && break
    kill -0 "$SIDECAR" 2>/dev/null || { echo "the sidecar exited"; exit 1; }
    sleep 1
done
cat "$OUT/sidecar.out"

echo "== 2. the Bridge tasks' segments: curobo-metal beside pvla-motion"
"$EXAMPLES/segments" \
    --endpoint "tcp/127.0.0.1:$PORT" --key "$KEY" --episodes "$EPISODES" --out "$RESULTS/segments.txt"

if [ "$MAIN" = 1 ]; then
    echo "== 3. the main job through the bridge on curobo-metal"
    "$PVLA" run examples/bridge_widowx_curobo.toml --out "$OUT/main" --no-overlays --quiet "$@" \
        | tee "$OUT/table.txt"
    mkdir -p docs/results/curobo_metal
    cp "$OUT/main/summary.json" "$OUT/main/episodes.jsonl" docs/results/curobo_metal/
    { echo "Command: plugins/executors/curobo-bridge/check.sh --main $*"; cat "$OUT/table.txt"; } \
        > docs/results/curobo_metal/table.txt
fi
