"""Helpers of the service tests (imported by name: tests/service is on sys.path under pytest)."""

from __future__ import annotations

import httpx
import numpy as np
from bfm_client import codec


def post_msgpack(client: httpx.Client, path: str, body: dict) -> httpx.Response:
    return client.post(
        path, content=codec.packb(body), headers={"content-type": codec.MSGPACK, "accept": codec.MSGPACK}
    )


def f32(rows: int, cols: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((rows, cols)).astype(np.float32)
