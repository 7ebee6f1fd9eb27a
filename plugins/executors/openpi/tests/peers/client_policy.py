"""openpi-client's own WebsocketClientPolicy against a Rust server (the interop peer).

`python client_policy.py ws://127.0.0.1:PORT` checks, printing `ok` at the end:
GET /healthz -> 200 "OK\n"; the metadata frame; an observation with two 224x224x3
uint8 images, a float64 state and a prompt comes back unchanged under `echo`, with
actions of shape (15, 8) float32 equal to arange/100; a `fail` prompt raises
RuntimeError carrying the server's text frame.
"""

import sys
import urllib.request

import numpy as np
from openpi_client import websocket_client_policy

from codec_vectors import equal

uri = sys.argv[1]
with urllib.request.urlopen(uri.replace("ws://", "http://") + "/healthz", timeout=5) as r:
    assert r.status == 200 and r.read() == b"OK\n", r.status

policy = websocket_client_policy.WebsocketClientPolicy(host=uri)
assert policy.get_server_metadata() == {"server": "pvla-rust-test"}, policy.get_server_metadata()

rng = np.random.default_rng(0)
obs = {
    "observation/exterior_image_1_left": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
    "observation/wrist_image_left": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
    "observation/joint_position": rng.normal(size=7),
    "observation/gripper_position": np.array([0.5]),
    "prompt": "echo",
}
for _ in range(3):
    reply = policy.infer(obs)
    why = equal(obs, reply["echo"])
    assert why is None, why
    want = np.arange(15 * 8, dtype=np.float32).reshape(15, 8) / 100.0
    why = equal(want, reply["actions"])
    assert why is None, why

try:
    policy.infer({"prompt": "fail"})
except RuntimeError as e:
    assert "scripted failure" in str(e), e
else:
    raise AssertionError("a failing policy did not raise")
print("ok")
