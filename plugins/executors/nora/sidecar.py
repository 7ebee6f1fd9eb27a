#!/usr/bin/env python3
"""The NORA sidecar: NORA-1.5 as a Pointing-VLA policy executor over Zenoh.

It serves the remote executor protocol of pvla-executors (protocol 2, wire
schema 2: crates/remote/src/lib.rs and crates/transport/README.md)
on `<key>/describe`, `<key>/reset` and `<key>/execute`. Each `execute` takes
the request's observation (RGB, instruction), asks the model for one chunk
and answers one `end_effector_deltas` command of its first `--horizon` rows
at 5 Hz (the WidowX's Bridge rate). The policy never says done: the world's
step limit ends the episode.

Models:
  --nora PATH   NORA-1.5's own code (a checkout of github.com/declare-lab/nora-1.5),
                imported from PATH: `inference.modelling_expert.VLAWithExpert`,
                weights from --model (a Hugging Face id or a local directory),
                `sample_actions(PIL image, instruction, num_steps)` -> normalized
                (1, 5, 7): dxyz, droll/pitch/yaw, gripper (0 close, 1 open).
                Nothing of NORA is in this repository.
  --stub        A STUB, for protocol tests only: no model, a fixed normalized
                chunk (row i, column j: -1 + 2 * ((7 i + j) mod 35) / 34, the
                gripper column replaced by 1 - (i mod 2)). It solves nothing.

Actions: with --stats (NORA's norm_stats.json) the sidecar unnormalizes with
`<unnorm-key>.action` q01/q99 (0.5 (x + 1) (q99 - q01) + q01 where the mask is
true) and states `actions:unnormalized` in its description; without, it sends
the model's normalized rows and states `actions:normalized`, and the Rust
executor `nora` unnormalizes them with the statistics of its pipeline.

    python3 sidecar.py --stub --listen tcp/127.0.0.1:7461
    python3 sidecar.py --nora ~/nora-1.5 --model declare-lab/nora-1.5 --stats norm_stats.json --listen tcp/0.0.0.0:7461
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../sidecar"))

import numpy as np  # noqa: E402

import pvla_sidecar  # noqa: E402
from pvla_sidecar import invalid  # noqa: E402

RATE_HZ = 5.0
VERSION = "0.1.0"
FRAME = "nora-sidecar"


class StubModel:
    """A STUB standing in for NORA-1.5 in protocol tests: fixed chunks."""

    name = "stub (protocol tests only, not a model)"

    def sample(self, rgb, instruction):
        i, j = np.meshgrid(np.arange(5), np.arange(7), indexing="ij")
        chunk = -1.0 + 2.0 * ((7 * i + j) % 35) / 34.0
        chunk[:, 6] = 1.0 - (np.arange(5) % 2)
        return chunk[None]


class NoraModel:
    """NORA-1.5 from its own code at a user-given path."""

    def __init__(self, path, model, num_steps, device):
        sys.path.insert(0, path)
        from inference.modelling_expert import VLAWithExpert  # NORA-1.5's code, not ours
        from PIL import Image

        self.image = Image
        self.model = VLAWithExpert.from_pretrained(model) if model else VLAWithExpert()
        self.model.to(device)
        self.model.eval()
        self.num_steps = num_steps
        self.name = f"NORA-1.5 ({model or 'default weights'}, {num_steps} flow steps)"

    def sample(self, rgb, instruction):
        image = self.image.fromarray(rgb).resize((224, 224))
        out = self.model.sample_actions(image, instruction, num_steps=self.num_steps)
        # Some revisions return (normalized, unnormalized): the first is used.
        if isinstance(out, (tuple, list)):
            out = out[0]
        if hasattr(out, "detach"):
            out = out.detach().float().cpu().numpy()
        return np.asarray(out, dtype=np.float64)


def load_stats(path, key):
    with open(path) as f:
        stats = json.load(f)
    if key not in stats:
        raise SystemExit(f"--stats {path}: no key {key!r} (it has {', '.join(stats)})")
    action = stats[key]["action"]
    q01, q99 = np.asarray(action["q01"], float), np.asarray(action["q99"], float)
    mask = np.asarray(action.get("mask", [True] * len(q01)), bool)
    if not (len(q01) == len(q99) == len(mask) == 7):
        raise SystemExit(f"--stats {path}: {key}.action is not 7-dimensional")
    return q01, q99, mask


class Sidecar:
    def __init__(self, model, horizon, stats):
        self.model = model
        self.horizon = horizon
        self.stats = stats
        self.calls = 0

    def handle(self, call, kind, header, body):
        """One call; the envelope's kind is not checked (the body is)."""
        reply_kind, reply = getattr(self, call)(body)
        return reply_kind, FRAME, reply

    def describe(self, body):
        if body.get("protocol") != pvla_sidecar.PROTOCOL:
            raise invalid(f"this sidecar speaks remote protocol version {pvla_sidecar.PROTOCOL}, the client {body.get('protocol')}")
        capability = "actions:unnormalized" if self.stats else "actions:normalized"
        description = pvla_sidecar.executor_description(
            name="nora-sidecar",
            version=VERSION,
            kind="policy",
            slots=[{"slot": "pick", "kind": "point"}, {"slot": "place", "kind": "point"}],
            commands=["end_effector_deltas"],
            observe_every_step=True,
            capabilities=[capability, f"model:{self.model.name}"],
        )
        return "description", pvla_sidecar.description("executor", description)

    def reset(self, body):
        for k in ("task", "episode"):
            if k not in body:
                raise invalid(f"reset: episode_spec has no `{k}`")
        return "control", {"protocol": pvla_sidecar.PROTOCOL}

    def execute(self, body):
        obs = body.get("observation")
        if not isinstance(obs, dict):
            raise invalid(f"execute step {body.get('step')}: no observation (a policy observes every step)")
        rgb = obs.get("rgb") or {}
        w, h, data = rgb.get("width"), rgb.get("height"), rgb.get("data")
        if not isinstance(data, bytes) or not isinstance(w, int) or not isinstance(h, int) or len(data) != w * h * 3:
            raise invalid(f"execute: observation rgb is not {w}x{h}x3 bytes")
        image = np.frombuffer(data, np.uint8).reshape(h, w, 3)
        instruction = obs.get("instruction")
        if not isinstance(instruction, str):
            raise invalid("execute: observation has no instruction")
        started = time.perf_counter()
        chunk = self.model.sample(image, instruction)
        seconds = time.perf_counter() - started
        if chunk.ndim != 3 or chunk.shape[0] != 1 or chunk.shape[2] != 7:
            raise RuntimeError(f"the model answered a chunk of shape {chunk.shape}, not (1, H, 7)")
        rows = chunk[0, : self.horizon]
        if self.stats:
            q01, q99, mask = self.stats
            rows = np.where(mask, 0.5 * (rows + 1.0) * (q99 - q01) + q01, rows)
        self.calls += 1
        return "execute_result", pvla_sidecar.execute_step(
            commands=[{"type": "end_effector_deltas", "rate_hz": RATE_HZ, "actions": rows.tolist()}],
            done=False,
            timings={"planning_s": seconds, "execution_s": 0.0},
        )


CALLS = ("describe", "reset", "execute")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    model = parser.add_mutually_exclusive_group(required=True)
    model.add_argument("--nora", metavar="PATH", help="a checkout of NORA-1.5's code (declare-lab/nora-1.5)")
    model.add_argument("--stub", action="store_true", help="a STUB model, for protocol tests only")
    parser.add_argument("--model", default="declare-lab/nora-1.5", help="weights for --nora (HF id or directory)")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--num-steps", type=int, default=10, help="flow-matching steps of the action expert")
    parser.add_argument("--horizon", type=int, default=5, help="rows of each chunk executed before the next query")
    parser.add_argument("--stats", help="NORA's norm_stats.json: send unnormalized actions")
    parser.add_argument("--unnorm-key", default="bridge_orig")
    parser.add_argument("--key", default="pvla/executor/nora")
    pvla_sidecar.add_session_arguments(parser)
    args = parser.parse_args()
    pvla_sidecar.check_key(args.key, "pvla/executor/")
    if args.horizon < 1:
        raise SystemExit(f"--horizon must be at least 1, got {args.horizon}")

    stats = load_stats(args.stats, args.unnorm_key) if args.stats else None
    model = StubModel() if args.stub else NoraModel(args.nora, args.model, args.num_steps, args.device)
    server = Sidecar(model, args.horizon, stats)
    answer = pvla_sidecar.Answerer(server.handle, frame_id=FRAME, undecodable="refuse")
    sends = "unnormalized" if stats else "normalized"
    pvla_sidecar.serve(args, args.key, CALLS, answer, f"ready {args.key} {model.name}, {sends} actions")


if __name__ == "__main__":
    main()
