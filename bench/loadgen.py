"""The /act throughput benchmark's load generator: wrk where it is installed, else bench/rawhttp.py's clients.

wrk (C, one thread, keep-alive) costs a few microseconds of CPU a request, so on the 2 cores it shares with
the server it does not cap what it measures; the asyncio clients cost ~40 us of this process's CPU a request
(about half a core at 64 connections), which the server then lacks. Each result names the generator.
wrk takes whole seconds only, so a run shorter than a second is run for one.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from bfm_client import codec

from bench import rawhttp

# Sends one prepared POST per request; prints the summary as one JSON line (latencies in microseconds).
_SCRIPT = """
local f = assert(io.open(os.getenv("BFM_WRK_BODY"), "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = os.getenv("BFM_WRK_TYPE")
wrk.headers["Accept"] = os.getenv("BFM_WRK_TYPE")
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    'BFM-WRK {"requests": %d, "duration_us": %d, "p50_us": %d, "p90_us": %d, "failed": %d}\\n',
    summary.requests, summary.duration, latency:percentile(50), latency:percentile(90),
    e.status + e.connect + e.read + e.write + e.timeout))
end
"""


@dataclass(frozen=True)
class Load:
    """One run: requests per second and the latency percentiles, in seconds."""

    requests_per_s: float
    p50_s: float
    p90_s: float


def generator() -> str:
    """Which generator `act_load` uses here, as the report names it."""
    if shutil.which("wrk") is None:
        return "bench/rawhttp.py (asyncio, this process; wrk is not installed)"
    banner = subprocess.run(["wrk", "-v"], capture_output=True, text=True, check=False).stdout.split("\n")[0]
    return " ".join(banner.split()[:2]) + " (1 thread)"


def act_load(port: int, body: bytes, connections: int, seconds: float, path: str = "/act") -> Load:
    """POST `body` (msgpack) on `connections` keep-alive connections for `seconds`."""
    if shutil.which("wrk") is not None:
        return _wrk(port, path, body, connections, seconds)
    rate, latencies = asyncio_load(port, path, body, connections, seconds)
    p50, p90 = np.percentile(latencies, [50, 90])
    return Load(rate, float(p50), float(p90))


def _wrk(port: int, path: str, body: bytes, connections: int, seconds: float) -> Load:
    with tempfile.TemporaryDirectory() as folder:
        script, body_file = Path(folder) / "post.lua", Path(folder) / "body"
        script.write_text(_SCRIPT)
        body_file.write_bytes(body)
        env = {**os.environ, "BFM_WRK_BODY": str(body_file), "BFM_WRK_TYPE": codec.MSGPACK}
        command = ["wrk", "-t1", f"-c{connections}", f"-d{max(1, math.ceil(seconds))}s", "-s", str(script)]
        out = subprocess.run(
            [*command, f"http://127.0.0.1:{port}{path}"], capture_output=True, text=True, env=env, check=True
        ).stdout
    line = next(line for line in out.splitlines() if line.startswith("BFM-WRK "))
    summary = json.loads(line.removeprefix("BFM-WRK "))
    if summary["failed"]:
        raise RuntimeError(f"wrk: {summary['failed']} of {summary['requests']} requests failed")
    rate = summary["requests"] / (summary["duration_us"] / 1e6)
    return Load(rate, summary["p50_us"] / 1e6, summary["p90_us"] / 1e6)


async def _client(port: int, prepared: bytes, stop: float, latencies: list[float]) -> None:
    connection = await rawhttp.Connection.open(port)
    try:
        while time.monotonic() < stop:
            sent = time.perf_counter()
            await connection.call(prepared)
            latencies.append(time.perf_counter() - sent)
    finally:
        connection.close()


def asyncio_load(port: int, path: str, body: bytes, connections: int, seconds: float) -> tuple[float, list[float]]:
    """bench/rawhttp.py's clients in this process: requests per second, and every request's latency in seconds."""
    prepared, latencies = rawhttp.request(port, path, body), []

    async def main() -> None:
        stop = time.monotonic() + seconds
        await asyncio.gather(*(_client(port, prepared, stop, latencies) for _ in range(connections)))

    started = time.perf_counter()
    asyncio.run(main())
    return len(latencies) / (time.perf_counter() - started), latencies
