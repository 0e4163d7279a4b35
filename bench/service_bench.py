"""/act over the wire: latency against in-process `act`, and throughput and latency under concurrent clients.

Run through `python -m bench`, which starts the servers; these functions only need their addresses.
"""

from __future__ import annotations

import time

import httpx
import numpy as np
import torch
from bfm_client import codec
from websockets.sync.client import connect

import model
from bench import loadgen
from bench.server import Server
from bench.timing import Rounds, median_call_seconds


def act_latency(bfm: model.BFM, url: str, calls: int, rounds: int) -> dict:
    """One observation per call: in-process `act`, POST /act in JSON and in msgpack, and WS /act/stream; the
    median call of each round (a loaded machine preempts some calls, which would dominate a mean)."""
    obs, z = np.zeros(bfm.obs_dim, np.float32), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()[0]
    json_body = {"obs": obs.tolist(), "z": z.tolist()}
    packed, headers = codec.packb({"obs": obs, "z": z}), {"content-type": codec.MSGPACK, "accept": codec.MSGPACK}
    with httpx.Client(base_url=url) as client, connect(url.replace("http", "ws") + "/act/stream") as ws:
        ws.send(codec.packb({"obs": obs, "z": z}))  # z once; later frames carry the observation only
        ws.recv()
        frame = codec.packb({"obs": obs})

        def ws_call():
            ws.send(frame)
            return codec.unpackb(ws.recv())

        times = Rounds.timed(
            {
                "in_process": lambda: bfm.act(obs, z).numpy(),
                "http_json": lambda: client.post("/act", json=json_body).json(),
                "http_msgpack": lambda: codec.unpackb(client.post("/act", content=packed, headers=headers).content),
                "websocket": ws_call,
            },
            calls,
            rounds,
            per_call=median_call_seconds,
        )
    names = {"http_json": "POST /act, JSON", "http_msgpack": "POST /act, msgpack", "websocket": "WS /act/stream"}
    return {
        "figures": {f"{name}_ms": 1e3 * times.median(name) for name in times.samples},
        "ratios": [
            times.ratio(name, "in_process", f"{label} median latency / in-process act (1 obs)")
            for name, label in names.items()
        ],
        "samples": times.samples,
    }


def act_load(
    port: int, obs_dim: int, z_dim: int, clients: int, seconds: float, path: str = "/act"
) -> tuple[float, list[float]]:
    """Requests per second from `clients` concurrent keep-alive connections of this process (one observation
    each, msgpack), and every request's latency in seconds."""
    return loadgen.asyncio_load(port, path, _act_body(obs_dim, z_dim), clients, seconds)


def _act_body(obs_dim: int, z_dim: int) -> bytes:
    return codec.packb({"obs": np.zeros(obs_dim, np.float32), "z": np.ones(z_dim, np.float32)})


BATCH_SERIES = ("bfm_act_batch_requests_sum", "bfm_act_batch_requests_count")  # requests, passes
IN_FLIGHT_S = 0.2  # far more than 64 requests take to be answered


def act_throughput(
    servers: dict[str, Server], obs_dim: int, z_dim: int, levels: tuple[int, ...], seconds: float, rounds: int
) -> dict:
    """Every (server, clients) pair once per round, in turns, from `bench.loadgen` (wrk where installed); mean
    requests per forward pass from /metrics (None for a server of several processes: a scrape sees one);
    latency percentiles are medians over the rounds."""
    body = _act_body(obs_dim, z_dim)
    rates: dict[str, list[float]] = {}
    latencies: dict[str, list[tuple[float, float]]] = {}  # (p50, p90) per round
    batches: dict[str, list[float]] = {}  # [requests, passes] over the rounds, from the servers' histograms
    for _ in range(rounds):
        for clients in levels:
            for name, server in servers.items():
                key = f"{name}@{clients}"
                counted = server.one_process
                before = server.settled_metrics(*BATCH_SERIES) if counted else None
                load = loadgen.act_load(server.port, body, clients, seconds)
                rates.setdefault(key, []).append(load.requests_per_s)
                latencies.setdefault(key, []).append((load.p50_s, load.p90_s))
                if counted:
                    after = server.settled_metrics(*BATCH_SERIES)
                    totals = batches.setdefault(key, [0.0, 0.0])
                    totals[0] += after[0] - before[0]
                    totals[1] += after[1] - before[1]
                else:
                    time.sleep(IN_FLIGHT_S)  # what settling waits for: the requests wrk left in flight
    samples = Rounds(rates)
    table = []
    for clients in levels:
        row = {"clients": clients}
        for name in servers:
            key = f"{name}@{clients}"
            row[f"{name}_requests_per_s"] = samples.median(key)
            p50, p90 = np.median(latencies[key], axis=0)
            row[f"{name}_p50_ms"], row[f"{name}_p90_ms"] = 1e3 * float(p50), 1e3 * float(p90)
            row[f"{name}_requests_per_pass"] = batches[key][0] / max(batches[key][1], 1.0) if key in batches else None
        table.append(row)
    ratios = [
        samples.ratio(f"batched@{c}", f"unbatched@{c}", f"/act throughput, {c} clients: batched / unbatched")
        for c in levels
    ]
    if "window_1ms" in servers:
        ratios += [
            samples.ratio(
                f"batched@{c}", f"window_1ms@{c}", f"/act throughput, {c} clients: 0.25 ms batching window / 1 ms"
            )
            for c in levels
        ]
    if "two_workers" in servers:
        ratios.append(
            samples.ratio(
                f"two_workers@{levels[-1]}",
                f"batched@{levels[-1]}",
                f"/act throughput, {levels[-1]} clients: 2 worker processes / 1",
            )
        )
    ratios += [
        samples.ratio(
            f"{name}@{levels[-1]}",
            f"{name}@{levels[0]}",
            f"/act throughput, {name}: {levels[-1]} / {levels[0]} clients",
        )
        for name in servers
    ]
    return {"figures": {"by_clients": table, "load_generator": loadgen.generator()}, "ratios": ratios, "samples": rates}
