#!/usr/bin/env python3
"""A Python Zenoh peer for pvla-transport's interop tests.

Decodes the msgpack envelopes documented in crates/transport/README.md with
nothing but `msgpack` and `struct`, and prints one JSON summary per message,
which the Rust test compares with the message it sent.

    zenoh_peer.py subscribe <endpoint> <key> <count>
    zenoh_peer.py queryable <endpoint> <key>
"""

import json
import struct
import sys

import msgpack
import zenoh


KINDS = {
    "episode_spec",
    "command",
    "apply_report",
    "evaluation",
    "control",
    "description",
    "scene_boxes",
    "grasp_hint_request",
    "grasp_pose",
    "error",
}
SCHEMA_VERSION = 2


def session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def f32s(data):
    if len(data) % 4:
        raise ValueError(f"f32 bin of {len(data)} bytes")
    return struct.unpack(f"<{len(data) // 4}f", data)


def heatmap(h):
    if h is None:
        return None
    values = f32s(h["data"])
    assert len(values) == h["height"] * h["width"], "heatmap size"
    return {"height": h["height"], "width": h["width"], "sum": sum(values)}


def summarize(envelope):
    kind = envelope["type"]
    body = envelope["body"]
    out = {"type": kind, "schema": envelope["schema"], "header": envelope["header"]}
    if kind == "spatial_target":
        out.update(
            slot=body["slot"],
            head=body["head"],
            kind=body["kind"],
            image_point=body["image_point"],
            heatmap=heatmap(body["heatmap"]),
            trajectory=body["trajectory"],
            robot_position=body["robot_position"],
        )
    elif kind == "observation":
        rgb = body["rgb"]
        assert isinstance(rgb["data"], bytes), "rgb must be bin"
        assert len(rgb["data"]) == rgb["width"] * rgb["height"] * 3
        depth = body["depth"]
        out.update(
            rgb={"width": rgb["width"], "height": rgb["height"], "sum": sum(rgb["data"])},
            depth=None
            if depth is None
            else {"width": depth["width"], "height": depth["height"], "sum": sum(f32s(depth["data"]))},
            camera=body["camera"],
            robot=body["robot"],
            instruction=body["instruction"],
            fields=body["fields"],
        )
    elif kind == "execute_request":
        out.update(
            targets=[
                {
                    "slot": t["slot"],
                    "kind": t["kind"],
                    "position": t["position"],
                    "orientation_xyzw": t["orientation_xyzw"],
                    "heatmap": heatmap(t["heatmap"]),
                    "trajectory": t["trajectory"],
                }
                for t in body["targets"]
            ],
            robot=body["robot"],
            obstacles=[o["name"] for o in body["collision"]["obstacles"]],
        )
    elif kind == "execute_result":
        # An ExecuteStep in pvla-interface's serde form (absent failure omitted).
        out.update(
            done=body["done"],
            failure=body.get("failure"),
            commands=body.get("commands", []),
            timings=body["timings"],
        )
    elif kind == "heartbeat":
        out.update(node=body["node"], sequence=body["sequence"])
    elif kind in KINDS:
        # Decoded; the Rust summary stops here too (tests/common/summary.rs).
        out["unsupported_by_python_peers"] = kind
    else:
        raise ValueError(f"unknown type {kind}")
    return out


def subscribe(endpoint, key, count):
    s = session(endpoint)
    sub = s.declare_subscriber(key)
    print("READY", flush=True)
    for _ in range(count):
        sample = sub.recv()
        envelope = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        print(json.dumps(summarize(envelope)), flush=True)
    s.close()


def queryable(endpoint, key):
    s = session(endpoint)
    q = s.declare_queryable(key)
    print("READY", flush=True)
    query = q.recv()
    request = msgpack.unpackb(query.payload.to_bytes(), raw=False)
    assert request["type"] == "execute_request", request["type"]
    body = request["body"]
    robot = body["robot"]
    reply = {
        "schema": SCHEMA_VERSION,
        "type": "execute_result",
        "header": {
            "stamp_ns": request["header"]["stamp_ns"] + 1,
            "frame_id": "python",
            "correlation_id": request["header"]["correlation_id"],
        },
        "body": {
            "commands": [
                {
                    "type": "joint_trajectory",
                    "joint_names": robot["joint_names"],
                    "dt": 0.1,
                    "positions": [robot["positions"]],
                }
            ],
            "done": True,
            "failure": {"stage": "place", "reason": "slots: " + ",".join(t["slot"] for t in body["targets"])},
            "timings": {"planning_s": 0.5, "execution_s": 1.5},
        },
    }
    query.reply(query.key_expr, msgpack.packb(reply, use_bin_type=True))
    query.drop()
    print("REPLIED", flush=True)
    s.close()


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "subscribe":
        subscribe(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    elif mode == "queryable":
        queryable(sys.argv[2], sys.argv[3])
    else:
        sys.exit(f"unknown mode {mode}")
