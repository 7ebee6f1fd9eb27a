#!/usr/bin/env bash
# Opt-in smoke test of the LIBERO world: the sidecar on tcp/127.0.0.1, driven
# by the project's own client (RemoteWorld), through every world call:
#
#   plugins/libero-world/check.sh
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
# the time of each call.
#
# Needs the venv setup.sh builds (PVLA_LIBERO_VENV, default
# $HOME/.cache/pvla-libero/venv); without it, it says so and stops.
# How long (2 shared cores): the debug build once; then about 1.5 minutes.
# Not part of .ci/run: the environment is 2.2 GB.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV="${PVLA_LIBERO_VENV:-$HOME/.cache/pvla-libero/venv}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "no LIBERO venv at $VENV: run plugins/libero-world/setup.sh first (or set PVLA_LIBERO_VENV)" >&2
    exit 1
fi
export PVLA_LIBERO_VENV="$VENV"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/pvla-target}"
cargo test -p pvla-libero-world --test remote_world -- --ignored --nocapture
