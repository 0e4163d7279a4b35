"""`bfm bench`: latency of POST /act and of WS /act/stream, JSON against msgpack, as percentiles."""

from __future__ import annotations

import argparse
import time

import numpy as np

from bfm_client.client import Client


def _timed(fn, n: int) -> np.ndarray:
    for _ in range(min(5, n)):  # warm up connections and the server's batcher
        fn()
    times = np.empty(n)
    for i in range(n):
        start = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - start
    return times * 1e3


def run(client: Client, args: argparse.Namespace) -> int:
    info = client.model_info()
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((args.batch, info.obs_dim)).astype(np.float32)
    z = rng.standard_normal(info.z_dim).astype(np.float32)
    z *= np.sqrt(info.z_dim) / np.linalg.norm(z)
    print(f"{client.base_url}: {args.n} calls each, {args.batch} row(s) of obs {info.obs_dim}, z {info.z_dim}")
    print(f"{'':<18}{'p50 ms':>9}{'p90 ms':>9}{'p99 ms':>9}{'mean ms':>9}{'calls/s':>9}")
    for wire in ("json", "msgpack"):
        with Client(client.base_url, api_key=client.headers.get("X-API-Key"), timeout=client.timeout, wire=wire) as c:
            rows = {f"POST /act {wire}": _timed(lambda: c.act(obs, z), args.n)}
            with c.act_stream(z) as stream:
                rows[f"WS stream {wire}"] = _timed(lambda: stream.send(obs), args.n)
        for name, ms in rows.items():
            p50, p90, p99 = np.percentile(ms, [50, 90, 99])
            print(f"{name:<18}{p50:9.2f}{p90:9.2f}{p99:9.2f}{ms.mean():9.2f}{1e3 / ms.mean():9.0f}")
    return 0
