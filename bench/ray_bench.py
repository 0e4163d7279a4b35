"""Ray Serve against uvicorn, side by side: /act throughput and rollout steps/s with 1 and 2 replicas, rollouts
on 1 and 2 of a replica's rollout actors, and what Ray's proxy adds to every request. Needs the ray extra; runs
alone (not part of `python -m bench`):

    python -m bench.ray_bench [--checkpoint DIR] [--out DIR] [--quick]

writes ray_results.md and ray_results.json into DIR (default bench/). Every server runs on this machine at
once: on 2 cores a second replica has no core of its own, so the replica ratios say what Ray costs here, not
what it scales to on a cluster.
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import httpx
import torch

import model
from bench import cli, report
from bench.rollout_bench import _served_jsonl
from bench.server import ROOT, Server
from bench.service_bench import act_load
from bench.timing import Rounds, median_call_seconds
from service.settings import Settings


@dataclass(frozen=True)
class Budget:
    clients: int = 16  # concurrent /act connections of the throughput runs
    act_s: float = 2.0  # per server per round
    rollout_steps: int = 200
    rollouts_at_once: int = 2
    health_calls: int = 200
    rounds: int = 3


FULL = Budget()
QUICK = Budget(clients=4, act_s=0.3, rollout_steps=20, health_calls=10, rounds=1)
REPLICAS = (1, 2)
ACTOR_CPUS = 0.1  # what each rollout actor reserves: every app must fit this one machine's CPUs in Ray


@dataclass
class Target:
    """One server under measurement: its port and the path prefix of its routes."""

    port: int
    prefix: str = ""

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}{self.prefix}"


def _rollout_rate(target: Target, body: dict, n: int) -> float:
    """Total steps/s of `n` JSON Lines rollouts started together."""
    clients = [httpx.Client(base_url=target.url, timeout=300) for _ in range(n)]
    try:
        with ThreadPoolExecutor(n) as pool:
            started = time.perf_counter()
            list(pool.map(lambda client: _served_jsonl(client, body), clients))
            return n * body["steps"] / (time.perf_counter() - started)
    finally:
        for client in clients:
            client.close()


def measure(bfm: model.BFM, targets: dict[str, Target], budget: Budget) -> dict:
    """Every target in turns within each round: one client's latency, many clients' throughput, rollouts."""
    body = {"z": bfm.sample_z(1, torch.Generator().manual_seed(1))[0].tolist(), "init": "default", "seed": 0}
    for target in targets.values():  # warm every replica's rollout workers and batch queues
        _rollout_rate(target, {**body, "steps": 5}, budget.rollouts_at_once)
        act_load(target.port, bfm.obs_dim, bfm.z_dim, budget.clients, 0.3, target.prefix + "/act")
    health, latency, throughput, rollouts = {}, {}, {}, {}
    for _ in range(budget.rounds):
        for name, target in targets.items():
            with httpx.Client(base_url=target.url) as client:  # no model, no batching: the transport alone
                health.setdefault(name, []).append(
                    median_call_seconds(lambda: client.get("/healthz").raise_for_status(), budget.health_calls)
                )
            path = target.prefix + "/act"
            _, seen = act_load(target.port, bfm.obs_dim, bfm.z_dim, 1, budget.act_s, path)
            latency.setdefault(name, []).append(sorted(seen)[len(seen) // 2])
            rate, _ = act_load(target.port, bfm.obs_dim, bfm.z_dim, budget.clients, budget.act_s, path)
            throughput.setdefault(name, []).append(rate)
            rate = _rollout_rate(target, {**body, "steps": budget.rollout_steps}, budget.rollouts_at_once)
            rollouts.setdefault(name, []).append(rate)
            # One rollout at a time keeps one worker (process or actor) busy: against n at once, on n of them.
            rate = _rollout_rate(target, {**body, "steps": budget.rollout_steps}, 1)
            rollouts.setdefault(f"{name}_one", []).append(rate)
    health, latency, throughput = Rounds(health), Rounds(latency), Rounds(throughput)
    rollouts = Rounds(rollouts)
    c, n = budget.clients, budget.rollouts_at_once
    ratios = [
        health.ratio("ray_1", "uvicorn", "GET /healthz median latency, one client: Ray Serve / uvicorn"),
        latency.ratio("ray_1", "uvicorn", "POST /act median latency, one client: Ray Serve (1 replica) / uvicorn"),
        throughput.ratio("ray_1", "uvicorn", f"/act throughput, {c} clients: Ray Serve 1 replica / uvicorn"),
        throughput.ratio("ray_2", "ray_1", f"/act throughput, {c} clients: Ray Serve 2 replicas / 1"),
        rollouts.ratio("ray_1", "uvicorn", f"total rollout steps/s, {n} at once: Ray Serve 1 replica / uvicorn"),
        rollouts.ratio("ray_2", "ray_1", f"total rollout steps/s, {n} at once: Ray Serve 2 replicas / 1"),
        rollouts.ratio("ray_1", "ray_1_one", f"total rollout steps/s, Ray Serve 1 replica: {n} actors busy / 1"),
        rollouts.ratio("uvicorn", "uvicorn_one", f"total rollout steps/s, uvicorn: {n} worker processes busy / 1"),
    ]
    figures = {
        "healthz_p50_ms": {name: 1e3 * health.median(name) for name in targets},
        "act_p50_ms": {name: 1e3 * latency.median(name) for name in targets},
        "ray_overhead_per_request_ms": 1e3 * (health.median("ray_1") - health.median("uvicorn")),
        "ray_overhead_per_act_ms": 1e3 * (latency.median("ray_1") - latency.median("uvicorn")),
        "act_requests_per_s": {name: throughput.median(name) for name in targets},
        "rollout_total_steps_per_s": {name: rollouts.median(name) for name in targets},
        "rollout_steps_per_s_one_at_a_time": {name: rollouts.median(f"{name}_one") for name in targets},
    }
    samples = {
        "healthz_s": health.samples,
        "latency_s": latency.samples,
        "act_per_s": throughput.samples,
        "rollout_steps_per_s": rollouts.samples,
    }
    return {"figures": figures, "ratios": ratios, "samples": samples, "budget": budget.__dict__}


def run(checkpoint: Path, budget: Budget) -> dict:
    import ray

    from service.engines.ray_local import local_serve

    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    bfm = model.load(checkpoint)
    settings = Settings(
        checkpoint=checkpoint.resolve(), rollout_workers=budget.rollouts_at_once, rollout_actor_cpus=ACTOR_CPUS
    )
    uvicorn = Server(checkpoint, "--rollout-workers", str(budget.rollouts_at_once)).wait_ready()
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
    try:
        with local_serve() as serve:
            targets = {"uvicorn": Target(uvicorn.port)}
            with (
                serve.serve_app(settings, "ray_1", replicas=1) as one,
                serve.serve_app(settings, "ray_2", replicas=2) as two,
            ):
                for name, running in (("ray_1", one), ("ray_2", two)):
                    targets[name] = Target(serve.port, running.url.removeprefix(f"http://127.0.0.1:{serve.port}"))
                return measure(bfm, targets, budget)
    finally:
        ray.shutdown()
        uvicorn.close()


def markdown(results: dict) -> str:
    m, f = results["machine"], results["figures"]
    lines = [
        "# Ray Serve against uvicorn",
        "",
        (
            f"{m['cpu']}, {m['cores']} cores (load {m['load_average_at_start']:.1f} at start), torch {m['torch']}, "
            f"ray {results['ray']}; `{results['checkpoint']}`. Every server on this one machine at once: with "
            f"{m['cores']} cores a second replica may have no core of its own. Each ratio is the median of "
            "per-round ratios (range in brackets)."
        ),
        "",
        "| comparison | ratio |",
        "|---|---:|",
    ]
    lines += [f"| {r['label']} | {r['ratio']:.3g} [{r['low']:.3g}, {r['high']:.3g}] |" for r in results["ratios"]]
    lines += [
        "",
        (
            f"Ray Serve adds {f['ray_overhead_per_request_ms']:.2f} ms to a request that does nothing (`GET /healthz`) "
            f"and {f['ray_overhead_per_act_ms']:.2f} ms to one `/act` (a lone one waits no batching window on either "
            "engine); medians, one client. Rollouts run in uvicorn's worker processes and in Ray Serve's rollout "
            "actors (each replica's own)."
        ),
        "",
        (
            "| server | /healthz p50 (ms) | /act p50, 1 client (ms) | /act requests/s | rollout steps/s "
            f"({results['budget']['rollouts_at_once']} at once, total) | rollout steps/s (1 at a time) |"
        ),
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name in f["act_p50_ms"]:
        lines.append(
            f"| {name} | {f['healthz_p50_ms'][name]:.2f} | {f['act_p50_ms'][name]:.2f} | "
            f"{f['act_requests_per_s'][name]:.0f} | "
            f"{f['rollout_total_steps_per_s'][name]:.0f} | {f['rollout_steps_per_s_one_at_a_time'][name]:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = cli.parser("python -m bench.ray_bench", __doc__, "a smoke run (~1 min): not figures to quote")
    args = parser.parse_args(argv)
    import ray

    machine, started = report.machine(), time.perf_counter()
    results = run(args.checkpoint, QUICK if args.quick else FULL)
    checkpoint = args.checkpoint.resolve()
    results |= {
        "machine": machine,
        "ray": ray.__version__,
        "quick": args.quick,
        "checkpoint": str(checkpoint.relative_to(ROOT) if checkpoint.is_relative_to(ROOT) else checkpoint),
        "wall_s": time.perf_counter() - started,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ray_results.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "ray_results.md").write_text(markdown(results))
    for ratio in results["ratios"]:
        print(f"{ratio['ratio']:10.3g}  {ratio['label']}")
    print(f"{results['wall_s']:.0f} s; wrote {args.out}/ray_results.md and ray_results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
