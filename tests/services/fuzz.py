"""A seeded generator of hostile messages, for the fuzz tests and benchmarks/fuzz_codec.py (test
support: it lives with the tests, not in a production package).

`cases(seed, n)` yields `(kind, payload_bytes)`; every kind is a way a message can be wrong (or,
for "valid", right): random bytes, truncations and bit flips of valid messages, random msgpack
trees (non-string keys, ext types, deep nesting, odd scalars), inconsistent or hostile array
blobs (huge claimed shapes, object dtypes), unknown versions, and valid-looking requests with
NaN / inf / out-of-range / oversized-batch poses. Pure: no transport.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import msgpack
import numpy as np

from services.codec import PROTOCOL_VERSION, pack

KINDS = (
    "random_bytes",
    "truncated",
    "bit_flip",
    "random_tree",
    "bad_blob",
    "bad_version",
    "bad_poses",
    "valid",
)


def _scalar(r: random.Random):
    return r.choice(
        [
            None, True, False, r.randint(-(2**63), 2**64 - 1), r.random() * 1e300,
            float("nan"), float("inf"), -0.0, "", "poses", "é✓", b"", r.randbytes(r.randint(0, 40)),
        ]
    )  # fmt: skip


def _tree(r: random.Random, depth: int):
    roll = r.random()
    if depth > 40 or roll < 0.4:
        return _scalar(r)
    if roll < 0.6:
        return [_tree(r, depth + 1) for _ in range(r.randint(0, 4))]
    if roll < 0.7:
        return msgpack.ExtType(r.randint(0, 127), r.randbytes(r.randint(0, 8)))
    keys = [r.choice(["v", "poses", "nd", "shape", "data", "x", 1, -3, 2.5, b"k", None, True])
            for _ in range(r.randint(0, 4))]  # fmt: skip
    return {k: _tree(r, depth + 1) for k in keys}


def _blob(r: random.Random) -> dict:
    nd = r.choice(["<f8", "<i4", "|b1", "|O", "<U4", "<M8[s]", "V8", "nonsense", "f8,f8", 7])
    shape = r.choice([[2], [3, 2], [-1], [2**40, 2**40], [0], [1.5], "2", [2] * 40])
    data = r.choice([b"", b"\x00" * 16, b"\x00" * 48, r.randbytes(r.randint(0, 64)), "text"])
    blob = {"nd": nd, "shape": shape, "data": data}
    if r.random() < 0.2:
        blob["extra"] = 1
    return blob


def _poses(r: random.Random) -> np.ndarray | list:
    n = r.choice([0, 1, 3, 33, 12_000, 20_001])  # 12k: too many rows; 20k: too many bytes
    poses = np.column_stack([r.uniform(-0.01, 0.12) * np.ones(n), np.zeros(n)])
    if n and r.random() < 0.6:
        i = r.randrange(n)
        poses[i, r.randrange(2)] = r.choice([np.nan, np.inf, -np.inf, 1e9, -5.0])
    return r.choice([poses, poses[:, :1], poses.astype(np.float32), poses.tolist(), "poses"])


def cases(seed: int, n: int) -> Iterator[tuple[str, bytes]]:
    r = random.Random(seed)
    valid = [pack({"poses": np.array([[0.05, 0.0], [0.06, 0.1]])}), pack({}), pack({"a": [1, 2]})]
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        if kind == "random_bytes":
            data = r.randbytes(r.randint(0, 200))
        elif kind == "truncated":
            base = r.choice(valid)
            data = base[: r.randrange(len(base))]
        elif kind == "bit_flip":
            data = bytearray(r.choice(valid))
            for _ in range(r.randint(1, 4)):
                data[r.randrange(len(data))] ^= 1 << r.randrange(8)
            data = bytes(data)
        elif kind == "random_tree":
            tree = _tree(r, 0)
            if isinstance(tree, dict) and r.random() < 0.5:
                tree["v"] = PROTOCOL_VERSION
            data = msgpack.packb(tree, use_bin_type=True)
        elif kind == "bad_blob":
            data = msgpack.packb({"v": PROTOCOL_VERSION, "poses": _blob(r)}, use_bin_type=True)
        elif kind == "bad_version":
            v = r.choice([0, 2, -1, "1", 1.0001, None, [1], 2**40])
            data = msgpack.packb({"v": v, "poses": [[0.05, 0.0]]}, use_bin_type=True)
        elif kind == "bad_poses":
            data = pack({"poses": _poses(r)})
        else:
            data = r.choice(valid)
        yield kind, data
