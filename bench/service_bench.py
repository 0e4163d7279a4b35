"""Service overheads, side by side in one run, as ratios against the same work done in-process.

    python -m bench.service_bench [--checkpoint DIR] [--json OUT]

Without --checkpoint a synthetic one is built (random weights at M-1 widths, a 5000-state buffer collected with
random actions): the ratios measure serving overheads, which do not depend on the weights being trained.
Servers run as `python -m service` subprocesses, so that the client's Python does not share a GIL with them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import torch
from bfm_client import codec
from websockets.sync.client import connect

import model
import sim
from service.rollouts import RolloutPlan, simulate

ROOT = Path(__file__).resolve().parents[1]
LATENCY_CALLS = 100
ROUNDS = 5
THROUGHPUT_S = 4.0
CLIENTS = 16
ROLLOUT_STEPS = 400


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """`python -m service` on a free port, until closed."""

    def __init__(self, checkpoint: Path, *flags: str) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        command = [
            sys.executable,
            "-m",
            "service",
            "--checkpoint",
            str(checkpoint),
            "--port",
            str(self.port),
            "--log-level",
            "warning",
            *flags,
        ]
        self.process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"server did not start: {self.process.communicate()[1]}")
            time.sleep(0.1)

    def close(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=30)


def _mean_seconds(fn, calls: int) -> float:
    for _ in range(min(calls, 20)):  # warm-up
        fn()
    started = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - started) / calls


def _interleaved(variants: dict, calls: int, rounds: int = ROUNDS) -> dict[str, float]:
    """Median over rounds of each variant's mean time, the variants taking turns: drift on a shared machine
    (other processes, frequency changes) then hits them all alike instead of whichever ran at the wrong time."""
    samples: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            samples[name].append(_mean_seconds(fn, calls))
    return {name: float(np.median(values)) for name, values in samples.items()}


def act_latency(bfm: model.BFM, url: str) -> dict[str, float]:
    obs, z = np.zeros(bfm.obs_dim, np.float32), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()[0]
    json_body = {"obs": obs.tolist(), "z": z.tolist()}
    packed, headers = codec.packb({"obs": obs, "z": z}), {"content-type": codec.MSGPACK, "accept": codec.MSGPACK}
    with httpx.Client(base_url=url) as client, connect(url.replace("http", "ws") + "/act/stream") as ws:
        ws.send(codec.packb({"obs": obs, "z": z}))
        ws.recv()
        frame = codec.packb({"obs": obs})

        def ws_call():
            ws.send(frame)
            return codec.unpackb(ws.recv())

        t = _interleaved(
            {
                "in_process": lambda: bfm.act(obs, z).numpy(),
                "http_json": lambda: client.post("/act", json=json_body).json(),
                "http_msgpack": lambda: codec.unpackb(client.post("/act", content=packed, headers=headers).content),
                "websocket": ws_call,
            },
            LATENCY_CALLS,
        )
    out = {f"{name}_ms": seconds * 1e3 for name, seconds in t.items()}
    for name in ("http_json", "http_msgpack", "websocket"):
        out[f"{name}_vs_in_process"] = t[name] / t["in_process"]
    return out


async def _raw_client(port: int, request: bytes, stop: float) -> int:
    # A minimal keep-alive HTTP/1.1 client (as wrk would be): httpx's own per-request cost (~1 ms) would
    # otherwise cap the load below what the server can take, and hide what batching changes.
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    done = 0
    try:
        while time.monotonic() < stop:
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = int(re.search(rb"content-length:\s*(\d+)", head, re.IGNORECASE).group(1))
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(f"/act answered {head.splitlines()[0]!r}")
            done += 1
    finally:
        writer.close()
    return done


def act_throughput(port: int, obs_dim: int, z_dim: int, clients: int = CLIENTS, seconds: float = THROUGHPUT_S) -> float:
    """Requests per second from `clients` concurrent keep-alive connections, one observation each (msgpack)."""
    body = codec.packb({"obs": np.zeros(obs_dim, np.float32), "z": np.ones(z_dim, np.float32)})
    head = (
        f"POST /act HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: {codec.MSGPACK}\r\n"
        f"Accept: {codec.MSGPACK}\r\nContent-Length: {len(body)}\r\n\r\n"
    )
    request = head.encode() + body

    async def main() -> int:
        stop = time.monotonic() + seconds
        return sum(await asyncio.gather(*(_raw_client(port, request, stop) for _ in range(clients))))

    started = time.perf_counter()
    done = asyncio.run(main())
    return done / (time.perf_counter() - started)


def rollout_rate(bfm: model.BFM, url: str) -> dict[str, float]:
    z = bfm.sample_z(1, torch.Generator().manual_seed(1))
    backend = sim.make_backend(bfm.metadata.get("backend"))
    body = {"z": z[0].tolist(), "steps": ROLLOUT_STEPS, "init": "default", "seed": 0}

    def in_process() -> None:
        plan = RolloutPlan(z=z, steps=ROLLOUT_STEPS, init="default", seed=0, mean=True, score=None)
        simulate(bfm, backend, plan, lambda *frame: True, threading.Event())

    with httpx.Client(base_url=url, timeout=120) as client:

        def served(**extra) -> None:
            answer = client.post("/rollout", json={**body, **extra.pop("body", {})}, **extra)
            assert answer.status_code == 200 and answer.content

        served(body={"steps": 5})  # the worker's backend is built on first use
        t = _interleaved(
            {
                "in_process": in_process,
                "served_jsonl": served,
                "served_msgpack": lambda: served(headers={"accept": codec.MSGPACK}),
            },
            calls=1,
            rounds=3,
        )
        recording = _interleaved(
            {
                "plain": lambda: served(body={"steps": 200}),
                "rrd": lambda: served(body={"steps": 200, "format": "rrd"}),
            },
            calls=1,
            rounds=3,
        )
    rate = {name: ROLLOUT_STEPS / seconds for name, seconds in t.items()}
    return {
        "in_process_steps_per_s": rate["in_process"],
        "served_jsonl_steps_per_s": rate["served_jsonl"],
        "served_msgpack_steps_per_s": rate["served_msgpack"],
        "served_jsonl_vs_in_process": rate["served_jsonl"] / rate["in_process"],
        "served_msgpack_vs_in_process": rate["served_msgpack"] / rate["in_process"],
        "plain_rollout_200_ms": recording["plain"] * 1e3,
        "rrd_rollout_200_ms": recording["rrd"] * 1e3,
        "rrd_vs_plain": recording["rrd"] / recording["plain"],
    }


def reward_by_name(bfm: model.BFM, checkpoint: Path, url: str) -> dict[str, float]:
    """Served /infer/reward on the cached buffer against recomputing features and B per request in-process."""
    buffer = model.load_inference_buffer(checkpoint)
    backend = sim.make_backend(bfm.metadata.get("backend"))
    reward_fn = sim.parse_reward({"name": "walk"})
    qpos, qvel, ctrl = (buffer[k].astype(np.float64) for k in ("qpos", "qvel", "ctrl"))

    def recompute():
        features = backend.extract_features(qpos, qvel, ctrl)
        return bfm.infer_reward(features.observation(), reward_fn(features).astype(np.float32))

    recomputed = _mean_seconds(recompute, 5)
    with httpx.Client(base_url=url, timeout=60) as client:
        served = _mean_seconds(lambda: client.post("/infer/reward", json={"reward": "walk"}).json(), 50)
    return {
        "buffer_states": len(qpos),
        "served_cached_ms": served * 1e3,
        "recompute_in_process_ms": recomputed * 1e3,
        "served_cached_vs_recompute": served / recomputed,
    }


def run(checkpoint: str | Path) -> dict:
    """Every measurement, with its ratios; takes about a minute on two cores."""
    checkpoint = Path(checkpoint)
    bfm = model.load(checkpoint)
    torch.set_num_threads(1)  # as the server does while serving (Settings.torch_threads): like for like
    results: dict = {
        "checkpoint": str(checkpoint),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    batched = Server(checkpoint)
    try:
        results["act_latency"] = act_latency(bfm, batched.url)
        batched_rps = act_throughput(batched.port, bfm.obs_dim, bfm.z_dim)
        results["rollout"] = rollout_rate(bfm, batched.url)
        results["infer_reward"] = reward_by_name(bfm, checkpoint, batched.url)
        batch_text = httpx.get(f"{batched.url}/metrics").text
    finally:
        batched.close()
    unbatched = Server(checkpoint, "--act-batch-window-ms", "0", "--act-max-batch-rows", "1")
    try:
        unbatched_rps = act_throughput(unbatched.port, bfm.obs_dim, bfm.z_dim)
    finally:
        unbatched.close()
    results["act_throughput"] = {
        "clients": CLIENTS,
        "batched_requests_per_s": batched_rps,
        "unbatched_requests_per_s": unbatched_rps,
        "batched_vs_unbatched": batched_rps / unbatched_rps,
        "mean_requests_per_batch": _mean_batch(batch_text),
    }
    return results


def _mean_batch(metrics_text: str) -> float:
    values = {}
    for line in metrics_text.splitlines():
        for key in ("bfm_act_batch_requests_sum", "bfm_act_batch_requests_count"):
            if line.startswith(key + " "):
                values[key] = float(line.split()[1])
    return values.get("bfm_act_batch_requests_sum", 0.0) / max(values.get("bfm_act_batch_requests_count", 1.0), 1.0)


def synthetic_checkpoint(folder: Path, buffer_states: int = 5000, seed: int = 0) -> Path:
    """Random weights at Meta Motivo M-1's widths (z 256, actor and F 1024, B 256) and a buffer of states visited
    with random actions: serving costs scale with the real network size, not with what the weights learnt."""
    from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig

    torch.manual_seed(seed)
    config = ModelConfig(
        obs_dim=67,
        action_dim=21,
        archi=ArchiConfig(
            z_dim=256,
            f=ForwardConfig(hidden_dim=1024),
            b=BackwardConfig(hidden_dim=256),
            actor=ActorConfig(hidden_dim=1024),
        ),
    )
    backend = sim.make_backend({"id": "dmc_humanoid", "actuation": "pd", "pd_scale": 0.15})
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {"qpos": [], "qvel": [], "ctrl": [], "action": []}
    backend.reset(seed=seed, init="random")
    for t in range(buffer_states):
        action = rng.uniform(-1, 1, backend.action_dim)
        try:
            backend.step(action)
        except sim.SimulationError:
            backend.reset(init="random")
        qpos, qvel = backend.get_state()
        for key, value in zip(rows, (qpos, qvel, backend.ctrl, action)):
            rows[key].append(value)
        if t % 100 == 99:
            backend.reset(init="random")
    model.BFM(config, model.FBNetworks(config), {"backend": backend.spec()}).save(folder)
    dtypes = {"qpos": np.float32, "qvel": np.float32, "ctrl": np.float16, "action": np.float16}
    model.save_inference_buffer(folder, {k: np.array(v, dtypes[k]) for k, v in rows.items()})
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, help="checkpoint folder (default: a synthetic one)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint or synthetic_checkpoint(Path(tmp) / "synthetic")
        started = time.perf_counter()
        results = run(checkpoint)
        results["bench_wall_s"] = time.perf_counter() - started
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
