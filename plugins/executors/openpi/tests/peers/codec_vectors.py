"""Fixed codec vectors from openpi-client's msgpack_numpy (the reference codec).

`python codec_vectors.py pack` prints one `name hex` line per vector, packed by
openpi_client.msgpack_numpy.packb. `python codec_vectors.py check NAME HEX` unpacks
the Rust-encoded HEX and exits 0 when it equals vector NAME (arrays compared by
dtype, shape and values), printing what differs otherwise.
"""

import sys

import numpy as np
from openpi_client import msgpack_numpy


def vectors():
    image = (np.arange(4 * 6 * 3) % 256).astype(np.uint8).reshape(4, 6, 3)
    return {
        "documented": {"a": np.arange(3, dtype=np.float32)},
        "observation": {
            "observation/exterior_image_1_left": image,
            "observation/wrist_image_left": image[::-1].copy(),
            "observation/joint_position": np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7]),
            "observation/gripper_position": np.array([0.25]),
            "prompt": "put the spoon on the towel",
        },
        "dtypes": {
            "u1": np.array([0, 1, 255], dtype=np.uint8),
            "i4": np.array([[-(2**31), 7], [0, 2**31 - 1]], dtype=np.int32),
            "i8": np.array([-(2**63), 2**63 - 1, 3], dtype=np.int64),
            "f4": np.array([1.5, -0.0, np.inf], dtype=np.float32),
            "f8": np.array([np.pi, -1e300], dtype=np.float64),
            "bool": np.array([True, False, True]),
        },
        "shapes": {
            "zero_d": np.array(2.5),
            "empty": np.zeros((0, 8), dtype=np.float32),
            "empty_1d": np.zeros((0,), dtype=np.uint8),
        },
        "scalars": {
            "f4": np.float32(1.5),
            "f8": np.float64(-2.25),
            "i8": np.int64(-3),
            "i4": np.int32(300),
            "u1": np.uint8(200),
            "bool": np.bool_(True),
        },
        "reply": {
            "actions": (np.arange(15 * 8, dtype=np.float32).reshape(15, 8) - 60.0) / 7.0,
            "policy_timing": {"infer_ms": 12.5},
            "server_timing": {"infer_ms": 13.0, "prev_total_ms": 40.25},
        },
        "plain": {"ints": [0, 127, 128, 255, 256, 65536, 2**32, -1, -32, -33, -128, -129, -40000, -(2**31) - 1],
                  "nested": {"list": [None, True, 1.25, "s", b"bytes"]}},
    }


def equal(a, b, at="$"):
    # np.float64 subclasses float and goes on the wire as a plain float: it
    # comes back as one, from any codec.
    if isinstance(a, np.float64) and not isinstance(a, np.ndarray):
        a = float(a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return f"{at}: {type(a)} vs {type(b)}"
        if a.dtype != b.dtype or a.shape != b.shape:
            return f"{at}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        if a.tobytes() != b.tobytes():
            return f"{at}: values differ"
        return None
    if isinstance(a, np.generic) or isinstance(b, np.generic):
        if type(a) is not type(b) or a != b:
            return f"{at}: {a!r} ({type(a)}) vs {b!r} ({type(b)})"
        return None
    if isinstance(a, dict):
        if not isinstance(b, dict) or list(a) != list(b):
            return f"{at}: keys {list(a)} vs {list(b) if isinstance(b, dict) else b!r}"
        for k in a:
            why = equal(a[k], b[k], f"{at}.{k}")
            if why:
                return why
        return None
    if isinstance(a, (list, tuple)):
        if not isinstance(b, (list, tuple)) or len(a) != len(b):
            return f"{at}: {a!r} vs {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            why = equal(x, y, f"{at}[{i}]")
            if why:
                return why
        return None
    if type(a) is not type(b) or a != b:
        return f"{at}: {a!r} vs {b!r}"
    return None


if __name__ == "__main__":
    if sys.argv[1] == "pack":
        for name, value in vectors().items():
            print(name, msgpack_numpy.packb(value).hex())
    else:
        name, data = sys.argv[2], bytes.fromhex(sys.argv[3])
        why = equal(vectors()[name], msgpack_numpy.unpackb(data))
        if why:
            print(why)
            sys.exit(1)
        print("equal")
