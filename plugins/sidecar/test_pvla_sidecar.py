"""Unit tests of the shared sidecar module, with fake queries (no Zenoh).

    python3 -m unittest plugins/sidecar/test_pvla_sidecar.py

Run by pvla-libero-world's `tests/sidecar_calls.rs` (needs msgpack and numpy).
"""

from __future__ import annotations

import inspect
import os
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

import pvla_sidecar  # noqa: E402


class FakePayload:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class FakeQuery:
    """What `Answerer` uses of a zenoh.Query; records the reply."""

    def __init__(self, payload: bytes | None, key_expr: str = "pvla/test/call"):
        self.payload = None if payload is None else FakePayload(payload)
        self.key_expr = key_expr
        self.replies: list[dict] = []
        self.errors: list[str] = []

    def reply(self, key_expr, data: bytes) -> None:
        self.replies.append(msgpack.unpackb(data, raw=False))

    def reply_err(self, data: bytes) -> None:
        self.errors.append(data.decode())


def request(kind: str, body: dict, correlation_id: int = 7, schema: int = 2) -> bytes:
    header = {"stamp_ns": 1, "frame_id": "test", "correlation_id": correlation_id}
    return msgpack.packb({"schema": schema, "type": kind, "header": header, "body": body}, use_bin_type=True)


def echo(call, kind, header, body):
    if body.get("refuse"):
        raise pvla_sidecar.Refusal("not_offered", "no such thing")
    if body.get("fail"):
        raise RuntimeError("boom")
    return "control", "here", {"protocol": 2}


class AnswererTest(unittest.TestCase):
    def answer(self, payload, **kw):
        q = FakeQuery(payload)
        pvla_sidecar.Answerer(echo, **kw)("call", q)
        return q

    def test_a_reply_carries_the_request_id_and_the_frame(self):
        q = self.answer(request("control", {"protocol": 2}, correlation_id=41))
        (r,) = q.replies
        self.assertEqual((r["schema"], r["type"], r["body"]), (2, "control", {"protocol": 2}))
        self.assertEqual((r["header"]["correlation_id"], r["header"]["frame_id"]), (41, "here"))

    def test_refusals_and_failures_are_error_replies(self):
        (r,) = self.answer(request("control", {"refuse": True})).replies
        self.assertEqual(r["body"], {"kind": "not_offered", "message": "no such thing"})
        (r,) = self.answer(request("control", {"fail": True}), name="w").replies
        self.assertEqual(r["body"], {"kind": "internal", "message": "w call: RuntimeError: boom"})
        (r,) = self.answer(request("control", {"fail": True})).replies
        self.assertEqual(r["body"]["message"], "RuntimeError: boom")

    def test_what_does_not_decode_is_a_transport_error_or_a_refusal(self):
        for payload in (b"\xc1", msgpack.packb([1]), request("control", {}, schema=1), None):
            q = self.answer(payload)
            self.assertEqual((len(q.replies), len(q.errors)), (0, 1), payload)
        q = self.answer(request("control", {}, schema=3), undecodable="refuse")
        (r,) = q.replies
        self.assertEqual(r["body"]["kind"], "invalid_request")
        self.assertIn("wire schema 3", r["body"]["message"])
        self.assertEqual(r["header"]["correlation_id"], 0)


class ParsersTest(unittest.TestCase):
    def refused(self, body) -> str:
        with self.assertRaises(pvla_sidecar.Refusal) as e:
            pvla_sidecar.command(body)
        self.assertEqual(e.exception.kind, "invalid_request")
        return e.exception.message

    def test_commands_are_checked_as_rust_checks_them(self):
        ok = pvla_sidecar.command({"type": "end_effector_deltas", "rate_hz": 5, "actions": [[0, 0, 0, 0, 0, 0, 1]]})
        self.assertEqual(ok["rate_hz"], 5.0)
        self.assertIn("nan", self.refused({"type": "end_effector_deltas", "rate_hz": 5.0, "actions": [[0, 0, float("nan"), 0, 0, 0, 1]]}))
        self.assertIn("body.actions[0]", self.refused({"type": "end_effector_deltas", "rate_hz": 5.0, "actions": [[0, 0]]}))
        self.assertIn("opening_m is for opening", self.refused({"type": "gripper", "action": "close", "opening_m": 0.04}))
        self.assertIn("rate_hz", self.refused({"type": "joint_velocities", "rate_hz": 0, "joint_names": [], "velocities": [], "gripper": []}))
        self.assertIn("none of", self.refused({"type": "teleport"}))

    def test_episode_specs_and_controls(self):
        self.assertEqual(pvla_sidecar.episode_spec({"task": "t", "episode": 3}), {"task": "t", "episode": 3, "seed": None})
        with self.assertRaises(pvla_sidecar.Refusal) as e:
            pvla_sidecar.control("control", {"protocol": 1}, "describe", server="world")
        self.assertIn("this world speaks version 2", e.exception.message)


class BuildersTest(unittest.TestCase):
    """Each builder writes exactly the fields it takes (what
    crates/interface/tests/forms.rs reads off its parameters)."""

    def test_builders_write_their_parameters(self):
        pose = pvla_sidecar.pose([0, 0, 0], [0, 0, 0, 1])
        robot = pvla_sidecar.robot(["a"], [0.5], pose)
        camera = pvla_sidecar.camera(4, 2, 1, 1, 2, 1, [0, 0, 1], [0, 0, 0, 1])
        rgb = np.zeros((2, 4, 3), np.uint8)
        depth = np.ones((2, 4), np.float32)
        cases = {
            pvla_sidecar.pose: pose,
            pvla_sidecar.robot: robot,
            pvla_sidecar.camera: camera,
            pvla_sidecar.observation: pvla_sidecar.observation(rgb, depth, camera, robot, "do it", {"source": "x"}),
            pvla_sidecar.apply_report: pvla_sidecar.apply_report(robot, 1.0, False),
            pvla_sidecar.execute_step: pvla_sidecar.execute_step([], True, {"stage": "grasp", "reason": "r"}, {"planning_s": 0.0, "execution_s": 0.0}, [{"segment": "s", "status": "Success", "solve_time_s": 0.1}], True),
            pvla_sidecar.executor_description: pvla_sidecar.executor_description("n", "1", "policy", [], [], True, ["c"]),
        }
        for builder, body in cases.items():
            self.assertEqual(sorted(body), sorted(inspect.signature(builder).parameters), builder.__name__)

    def test_absent_values_are_left_out(self):
        self.assertEqual(list(pvla_sidecar.execute_step([], False)), ["commands", "done"])
        self.assertNotIn("end_effector", pvla_sidecar.robot([], [], None))
        obs = pvla_sidecar.observation(np.zeros((2, 4, 3), np.uint8), None, {}, {}, "", {})
        self.assertNotIn("depth", obs)
        self.assertEqual(len(obs["rgb"]["data"]), 24)


if __name__ == "__main__":
    unittest.main()
