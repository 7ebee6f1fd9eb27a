"""The LIBERO sidecar's calls, answered by its `Server` over a fake world
with fake queries: what can be checked without the LIBERO venv (plain
python3 with msgpack and numpy; no Zenoh, no simulator).

    python3 -m unittest plugins/worlds/libero/tests/sidecar_calls.py

Run by `tests/sidecar_calls.rs`. The real world is checked by check.sh.
"""

from __future__ import annotations

import json
import math
import os
import sys
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "../../../sidecar"))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

import sidecar  # noqa: E402  (plugins/worlds/libero/sidecar.py)
from test_pvla_sidecar import FakeQuery, request  # noqa: E402


class FakeWorld:
    """LiberoWorld's surface, answering as it answers."""

    def __init__(self):
        self.applied = []

    def _robot(self):
        return {"joint_names": ["j1", "j2"], "positions": [0.1, 0.2], "end_effector": {"position": [0.4, 0.0, 0.3], "orientation_xyzw": [0, 0, 0, 1]}}

    def describe(self, name, version):
        return {"name": name, "version": version, "tasks": ["libero_spatial_00"], "commands": ["end_effector_deltas", "gripper"]}

    def reset(self, spec):
        if spec["episode"] >= 50:
            raise sidecar.pvla_sidecar.invalid(f"init state {spec['episode']} is out of range")
        self.spec = spec
        return self.observe()

    def observe(self):
        cam = {"width": 4, "height": 2, "fx": 1.0, "fy": 1.0, "cx": 2.0, "cy": 1.0, "translation": [0, 0, 1], "rotation_xyzw": [1, 0, 0, 0]}
        return {
            "rgb": np.arange(24, dtype=np.uint8).reshape(2, 4, 3),
            "depth": np.full((2, 4), 0.5, np.float32),
            "camera": cam,
            "robot": self._robot(),
            "instruction": "put the bowl on the plate",
            "fields": {"source": "bowl"},
        }

    def apply(self, command):
        if command["type"] == "joint_trajectory":
            raise RuntimeError("the simulator broke")
        self.applied.append(command)
        return {"robot": self._robot(), "time_s": 0.05 * len(self.applied), "episode_over": False}

    def evaluate(self):
        return {"success": False, "failure": {"stage": "grasp", "reason": "not grasped"}, "facts": {"grasped": False}, "time_s": 1.0}

    def collision_boxes(self):
        return []


class LiberoSidecarTest(unittest.TestCase):
    def setUp(self):
        self.world = FakeWorld()
        self.answer = sidecar.pvla_sidecar.Answerer(sidecar.Server(self.world, "0.1.0 (test)").handle, name=sidecar.NAME)

    def call(self, call, kind, body):
        q = FakeQuery(request(kind, body, correlation_id=99))
        self.answer(call, q)
        self.assertEqual(q.errors, [])
        (r,) = q.replies
        self.assertEqual(r["header"]["correlation_id"], 99)
        return r["type"], r["header"]["frame_id"], r["body"]

    def test_describe_sends_the_world_description_as_json(self):
        kind, frame, body = self.call("describe", "control", {"protocol": 2})
        self.assertEqual((kind, frame, body["protocol"], body["kind"]), ("description", "pvla-remote", 2, "world"))
        self.assertEqual(json.loads(body["json"])["name"], "libero-world")
        kind, _, body = self.call("describe", "control", {"protocol": 1})
        self.assertEqual(kind, "error")
        self.assertEqual(body["message"], "the request speaks remote protocol version 1, this world speaks version 2")

    def test_reset_answers_the_observation(self):
        kind, frame, obs = self.call("reset", "episode_spec", {"task": "libero_spatial_00", "episode": 0, "seed": 3})
        self.assertEqual((kind, frame), ("observation", "camera"))
        self.assertEqual(self.world.spec, {"task": "libero_spatial_00", "episode": 0, "seed": 3})
        self.assertEqual((obs["rgb"]["width"], obs["rgb"]["height"], len(obs["rgb"]["data"])), (4, 2, 24))
        self.assertEqual(np.frombuffer(obs["depth"]["data"], "<f4").tolist(), [0.5] * 8)
        self.assertEqual(obs["camera"]["robot_from_camera_rotation_xyzw"], [1.0, 0.0, 0.0, 0.0])
        self.assertEqual(obs["robot"]["end_effector"]["position"], [0.4, 0.0, 0.3])
        self.assertEqual(obs["fields"], {"source": "bowl"})
        kind, _, body = self.call("reset", "episode_spec", {"task": "libero_spatial_00", "episode": 50})
        self.assertEqual((kind, body["kind"]), ("error", "invalid_request"))
        kind, _, body = self.call("reset", "control", {"protocol": 2})
        self.assertEqual(body["message"], "`reset` takes a episode_spec request, got control")

    def test_apply_checks_the_command_first(self):
        kind, frame, report = self.call("apply", "command", {"type": "end_effector_deltas", "rate_hz": 20.0, "actions": [[0.0] * 6 + [1.0]]})
        self.assertEqual((kind, frame, report["time_s"], report["episode_over"]), ("apply_report", "base_link", 0.05, False))
        kind, _, body = self.call("apply", "command", {"type": "end_effector_deltas", "rate_hz": 20.0, "actions": [[math.nan] + [0.0] * 5 + [1.0]]})
        self.assertEqual((kind, body["kind"]), ("error", "invalid_request"))
        self.assertIn("nan", body["message"])
        self.assertEqual(len(self.world.applied), 1)
        kind, _, body = self.call("apply", "command", {"type": "joint_trajectory", "joint_names": ["j1"], "dt": 0.1, "positions": [[0.0]]})
        self.assertEqual(body, {"kind": "internal", "message": "libero-world apply: RuntimeError: the simulator broke"})

    def test_the_other_calls(self):
        kind, _, body = self.call("evaluate", "control", {"protocol": 2})
        self.assertEqual((kind, body["success"]), ("evaluation", False))
        kind, frame, body = self.call("collision_boxes", "control", {"protocol": 2})
        self.assertEqual((kind, frame, body), ("scene_boxes", "base_link", {"boxes": []}))
        kind, _, body = self.call("grasp_hint", "grasp_hint_request", {"pick": [0.4, 0.0, 0.1]})
        self.assertEqual((kind, body["kind"]), ("error", "not_offered"))

    def test_an_undecodable_request_gets_the_transport_error_reply(self):
        q = FakeQuery(msgpack.packb({"schema": 1}))
        self.answer("observe", q)
        self.assertEqual(q.replies, [])
        self.assertEqual(q.errors, ["wire schema 1 is not supported (this sidecar speaks schema 2)"])


if __name__ == "__main__":
    unittest.main()
