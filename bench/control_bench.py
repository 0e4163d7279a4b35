"""Control beside bulk work: 8 closed loops on POST /act at the control rate, alone and while 4 other
clients ask for named-reward z (a different reward every request, so no cache can answer it).

Each control client sends one observation, waits for its action, then sleeps to its next tick (no catch-up
bursts: a late loop just loses ticks), as a robot at 40 Hz would. Alone and beside bulk take turns in rounds;
the ratios are /act p99 beside bulk over alone, and the slowest control client's rate over the target rate.
"""

from __future__ import annotations

import asyncio
import itertools
import time

import numpy as np
from bfm_client import codec

from bench import rawhttp
from bench.timing import Rounds

CONTROL_CLIENTS = 8
BULK_CLIENTS = 4
CONTROL_HZ = 40.0


async def _control_loop(port: int, prepared: bytes, stop: float, latencies: list[float]) -> int:
    connection = await rawhttp.Connection.open(port)
    period, done = 1.0 / CONTROL_HZ, 0
    tick = time.monotonic()
    try:
        while (now := time.monotonic()) < stop:
            if tick > now:
                await asyncio.sleep(tick - now)
            sent = time.perf_counter()
            await connection.call(prepared)
            latencies.append(time.perf_counter() - sent)
            done += 1
            tick = max(tick + period, time.monotonic() - period)  # at most one tick of lag carried
    finally:
        connection.close()
    return done


def _bulk_body(port: int, speed: float) -> bytes:
    terms = [{"name": "stand"}, {"name": "move", "params": {"speed": speed}}]
    return rawhttp.json_request(port, "/infer/reward", {"reward": {"combine": "product", "terms": terms}})


async def _bulk_loop(port: int, speeds: itertools.count, stop: float) -> int:
    connection = await rawhttp.Connection.open(port)
    done = 0
    try:
        while time.monotonic() < stop:
            await connection.call(_bulk_body(port, 0.5 + next(speeds) * 1e-4))
            done += 1
    finally:
        connection.close()
    return done


def _phase(port: int, prepared: bytes, seconds: float, bulk: bool) -> tuple[list[float], list[float], int]:
    latencies: list[float] = []

    async def main() -> tuple[list[int], list[int]]:
        stop = time.monotonic() + seconds
        speeds = itertools.count()
        control = [_control_loop(port, prepared, stop, latencies) for _ in range(CONTROL_CLIENTS)]
        others = [_bulk_loop(port, speeds, stop) for _ in range(BULK_CLIENTS if bulk else 0)]
        results = await asyncio.gather(*control, *others)
        return list(results[:CONTROL_CLIENTS]), list(results[CONTROL_CLIENTS:])

    started = time.perf_counter()
    actions, bulk_done = asyncio.run(main())
    elapsed = time.perf_counter() - started
    return latencies, [n / (elapsed * CONTROL_HZ) for n in actions], sum(bulk_done)


def control_beside_bulk(port: int, obs_dim: int, z_dim: int, seconds: float, rounds: int) -> dict:
    body = codec.packb({"obs": np.zeros(obs_dim, np.float32), "z": np.ones(z_dim, np.float32)})
    prepared = rawhttp.request(port, "/act", body)
    _phase(port, prepared, 0.5, bulk=True)  # warm-up: first requests of every kind
    p50: dict[str, list[float]] = {"alone": [], "beside_bulk": []}
    p99: dict[str, list[float]] = {"alone": [], "beside_bulk": []}
    slowest: dict[str, list[float]] = {"alone": [], "beside_bulk": []}  # the slowest client's share of 40 Hz
    bulk_requests = []
    for _ in range(rounds):
        for name in ("alone", "beside_bulk"):
            latencies, rates, bulk_done = _phase(port, prepared, seconds, bulk=name == "beside_bulk")
            p99[name].append(float(np.percentile(latencies, 99)))
            p50[name].append(float(np.percentile(latencies, 50)))
            slowest[name].append(min(rates))
            if bulk_done:
                bulk_requests.append(bulk_done / seconds)
    times = {**{f"p99_{k}": v for k, v in p99.items()}, **{f"rate_{k}": v for k, v in slowest.items()}}
    samples = Rounds({**times, "target": [1.0] * rounds})
    label = f"{CONTROL_CLIENTS} /act clients at {CONTROL_HZ:.0f} Hz"
    return {
        "figures": {
            "p50_alone_ms": 1e3 * float(np.median(p50["alone"])),
            "p99_alone_ms": 1e3 * samples.median("p99_alone"),
            "p50_beside_bulk_ms": 1e3 * float(np.median(p50["beside_bulk"])),
            "p99_beside_bulk_ms": 1e3 * samples.median("p99_beside_bulk"),
            "slowest_control_rate_alone": samples.median("rate_alone"),
            "slowest_control_rate_beside_bulk": samples.median("rate_beside_bulk"),
            "bulk_requests_per_s": float(np.median(bulk_requests)) if bulk_requests else 0.0,
            "seconds_per_phase": seconds,
        },
        "ratios": [
            samples.ratio("p99_beside_bulk", "p99_alone", f"{label}: /act p99 beside {BULK_CLIENTS} bulk / alone"),
            samples.ratio("rate_alone", "target", f"{label}, alone: slowest client's rate / {CONTROL_HZ:.0f} Hz"),
            samples.ratio(
                "rate_beside_bulk", "target", f"{label}, beside bulk: slowest client's rate / {CONTROL_HZ:.0f} Hz"
            ),
        ],
        "samples": samples.samples,
    }
