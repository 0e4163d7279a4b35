"""Every measurement in one run: the in-process ones first, then two servers side by side (batched and not).

`Budget` bounds the counts and times; `QUICK` is the smoke test's, `FULL` the report's (a few minutes).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import torch

import model
from bench.codec_bench import codec_round_trip
from bench.model_bench import s1_model_figures
from bench.relabel import named_reward_inference, vectorised_vs_suite
from bench.rollout_bench import rollout_concurrency, rollout_modes
from bench.server import UNBATCHED_FLAGS, Server
from bench.service_bench import act_latency, act_throughput


@dataclass(frozen=True)
class Budget:
    rounds: int = 5  # of the short comparisons (latency, codec, reward inference)
    latency_calls: int = 100
    clients: tuple[int, ...] = (1, 4, 16, 64)
    throughput_s: float = 1.5  # per (server, clients) pair per round
    throughput_rounds: int = 3
    rollout_steps: int = 400
    rollouts_at_once: tuple[int, ...] = (1, 2, 4)
    rollout_rounds: int = 3
    reward_calls: int = 20
    relabel_states: int = 10_000
    relabel_rounds: int = 3
    codec_calls: int = 10
    model_calls: int = 5
    model_rounds: int = 3
    model_backward_states: int = 100_000


FULL = Budget()
QUICK = Budget(
    rounds=2,
    latency_calls=10,
    throughput_s=0.25,
    throughput_rounds=1,
    rollout_steps=40,
    rollout_rounds=1,
    reward_calls=3,
    relabel_states=200,
    relabel_rounds=1,
    codec_calls=2,
    model_calls=2,
    model_rounds=1,
    model_backward_states=2_000,
)

TITLES = {
    "act_latency": "/act latency against in-process act",
    "act_throughput": "/act throughput with concurrent clients, batched and unbatched",
    "rollout_modes": "Rollout steps per second: in-process, served, recorded",
    "rollout_concurrency": "Rollouts at once",
    "reward_inference": "Named reward inference: repeated against first (z cache), cached buffer against recomputing B",
    "relabel": "Relabelling: vectorised against the suite per state",
    "codec": "Wire codec: msgpack against JSON",
    "model_s1": "In-process model at S-1 size (random weights)",
}


def run(checkpoint: Path, budget: Budget = FULL) -> dict:
    started = time.perf_counter()
    bfm = model.load(checkpoint)
    b = budget
    sections: dict[str, dict] = {}
    torch.set_num_threads(1)  # as the server serves (Settings.torch_threads): like for like
    # In-process only first, before any server runs.
    sections["model_s1"] = s1_model_figures(b.model_calls, b.model_rounds, b.model_backward_states)
    sections["codec"] = codec_round_trip(bfm.obs_dim, b.codec_calls, b.rounds)
    sections["relabel"] = vectorised_vs_suite(b.relabel_states, b.relabel_rounds)

    batched_flags = ("--rollout-workers", str(max(b.rollouts_at_once)))
    servers = {"batched": Server(checkpoint, *batched_flags), "unbatched": Server(checkpoint, *UNBATCHED_FLAGS)}
    try:
        for server in servers.values():
            server.wait_ready()
        url = servers["batched"].url
        sections["act_latency"] = act_latency(bfm, url, b.latency_calls, b.rounds)
        sections["act_throughput"] = act_throughput(
            servers, bfm.obs_dim, bfm.z_dim, b.clients, b.throughput_s, b.throughput_rounds
        )
        sections["rollout_modes"] = rollout_modes(bfm, url, b.rollout_steps, b.rollout_rounds)
        sections["rollout_concurrency"] = rollout_concurrency(
            bfm, url, b.rollout_steps, b.rollouts_at_once, b.rollout_rounds
        )
        sections["reward_inference"] = named_reward_inference(checkpoint, url, b.reward_calls, b.rounds)
    finally:
        for server in servers.values():
            server.close()
    ordered = {key: {"title": title, **sections[key]} for key, title in TITLES.items()}
    return {
        "checkpoint": str(checkpoint),
        "checkpoint_dims": {"obs": bfm.obs_dim, "action": bfm.action_dim, "z": bfm.z_dim},
        "servers": {name: list(server.flags) for name, server in servers.items()},
        "budget": dataclasses.asdict(budget),
        "sections": ordered,
        "wall_s": time.perf_counter() - started,
    }
