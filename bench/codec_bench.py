"""The wire codec on a large array: msgpack (raw float32 buffers) against JSON (lists of floats), both ways.

The body is what a client sends for a batch of observations, {"obs": 1,000 x obs_dim float32}; encoding is
the service's own `wire.encode` (which the SDK's codec also backs), decoding ends at a float32 array.
"""

from __future__ import annotations

import json

import numpy as np
from bfm_client import codec

from bench.timing import Rounds
from service.wire import encode

ROWS = 1000


def _json_round_trip(payload: dict) -> np.ndarray:
    return np.asarray(json.loads(encode(payload, msgpack=False))["obs"], dtype=np.float32)


def _msgpack_round_trip(payload: dict) -> np.ndarray:
    return codec.unpackb(encode(payload, msgpack=True))["obs"]


def codec_round_trip(obs_dim: int, calls: int, rounds: int) -> dict:
    obs = np.random.default_rng(0).standard_normal((ROWS, obs_dim)).astype(np.float32)
    payload = {"obs": obs}
    for round_trip in (_json_round_trip, _msgpack_round_trip):
        if not np.array_equal(round_trip(payload), obs):
            raise AssertionError(f"{round_trip.__name__} does not give the array back exactly")
    times = Rounds.timed(
        {
            "json_encode": lambda: encode(payload, msgpack=False),
            "msgpack_encode": lambda: encode(payload, msgpack=True),
            "json_round_trip": lambda: _json_round_trip(payload),
            "msgpack_round_trip": lambda: _msgpack_round_trip(payload),
        },
        calls,
        rounds,
        warmup=2,
    )
    sizes = {"json_bytes": len(encode(payload, msgpack=False)), "msgpack_bytes": len(encode(payload, msgpack=True))}
    size_ratio = sizes["json_bytes"] / sizes["msgpack_bytes"]
    shape = f"{ROWS} x {obs_dim} float32"
    return {
        "figures": {f"{name}_ms": 1e3 * times.median(name) for name in times.samples} | sizes,
        "ratios": [
            times.ratio("json_round_trip", "msgpack_round_trip", f"{shape}, encode + decode time: JSON / msgpack"),
            times.ratio("json_encode", "msgpack_encode", f"{shape}, encode time: JSON / msgpack"),
            {
                "label": f"{shape}, body size: JSON / msgpack",
                "ratio": size_ratio,
                "low": size_ratio,
                "high": size_ratio,
                "rounds": 1,
            },
        ],
        "samples": times.samples,
    }
