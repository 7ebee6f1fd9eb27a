#!/usr/bin/env bash
# Opt-in: the sidecar, unchanged, against PyPI `curobo-metal` (a third-party
# reimplementation of cuRobo v0.8's planner API on PyTorch CPU/MPS), with the
# exported WidowX configuration. Builds its own venv (PyTorch wheels: several
# GB, minutes to download and install), exports the robot, starts the sidecar
# with --backend curobo and runs the bridge protocol tests against it.
#
#   plugins/curobo-bridge/check.sh            # venv in ${CUROBO_VENV:-$HOME/.cache/pvla-curobo-venv}
#
# Not part of .ci/run: the environment alone is larger than CI's budget.
set -euo pipefail
cd "$(dirname "$0")/../.."

VENV="${CUROBO_VENV:-$HOME/.cache/pvla-curobo-venv}"
PORT="${CUROBO_PORT:-7460}"
KEY="pvla/planner/curobo"

if [ ! -x "$VENV/bin/python" ]; then
    echo "== venv $VENV (curobo-metal, PyTorch CPU wheels)"
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --upgrade pip
    # The CPU wheel index keeps the CUDA libraries out (about 1 GB instead of 5.6 GB).
    "$VENV/bin/pip" install -q torch --index-url https://download.pytorch.org/whl/cpu \
        || "$VENV/bin/pip" install -q torch
    "$VENV/bin/pip" install -q curobo-metal==1.0.1 eclipse-zenoh==1.10.2 msgpack==1.2.4 PyYAML==6.0.3
fi
"$VENV/bin/python" -c "import curobo.motion_planner, importlib.metadata as m; print('curobo-metal', m.version('curobo-metal'))"

echo "== export the robot"
OUT="$(mktemp -d)"
trap 'kill "${SIDECAR:-0}" 2>/dev/null || true; rm -rf "$OUT"' EXIT
cargo run -q -p pvla -- robot export --out "$OUT"

echo "== sidecar on curobo-metal"
"$VENV/bin/python" plugins/curobo-bridge/sidecar.py --robot "$OUT/wx250s.yml" \
    --listen "tcp/127.0.0.1:$PORT" --key "$KEY" --backend curobo > "$OUT/sidecar.out" &
SIDECAR=$!
for _ in $(seq 600); do
    grep -q '^ready ' "$OUT/sidecar.out" 2>/dev/null && break
    kill -0 "$SIDECAR" 2>/dev/null || { echo "the sidecar exited"; exit 1; }
    sleep 1
done
cat "$OUT/sidecar.out"

echo "== plans through the bridge"
PVLA_CUROBO_ENDPOINT="tcp/127.0.0.1:$PORT" PVLA_CUROBO_KEY="$KEY" \
    cargo test -q -p pvla-curobo-bridge --test bridge -- --ignored --nocapture
