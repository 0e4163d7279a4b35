"""In-process model figures at Meta Motivo S-1 sizes (z 256, hidden 1024, obs 358, action 69), random weights.

python -m bench.model_bench
"""

from __future__ import annotations

import json
import tempfile
import time

import torch

import model
from bench.timing import Rounds, mean_seconds
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig

S1_CONFIG = ModelConfig(
    obs_dim=358,
    action_dim=69,
    archi=ArchiConfig(
        z_dim=256,
        f=ForwardConfig(hidden_dim=1024, hidden_layers=2, embedding_layers=2),
        b=BackwardConfig(hidden_dim=256, hidden_layers=2),
        actor=ActorConfig(hidden_dim=1024, hidden_layers=2, embedding_layers=2),
    ),
)
BATCH = 256


def s1_model_figures(calls: int = 20, rounds: int = 3, backward_states: int = 100_000) -> dict:
    """Load time, act on 1 and on 256 observations, and B over `backward_states` states, with the torch
    threads the caller set."""
    bfm = model.BFM(S1_CONFIG, model.FBNetworks(S1_CONFIG))
    with tempfile.TemporaryDirectory() as folder:
        bfm.save(folder)
        started = time.perf_counter()
        bfm = model.load(folder)
        load_s = time.perf_counter() - started
    obs = torch.randn(backward_states, bfm.obs_dim)
    z = bfm.sample_z(BATCH)
    times = Rounds.of(
        {
            "act_1": lambda: mean_seconds(lambda: bfm.act(obs[:1], z[:1]), calls, warmup=1),
            "act_256": lambda: mean_seconds(lambda: bfm.act(obs[:BATCH], z), calls, warmup=1),
            "backward": lambda: mean_seconds(lambda: bfm.backward(obs), 1, warmup=0),
        },
        rounds,
    )
    per_obs = Rounds({"batched": [t / BATCH for t in times.samples["act_256"]], "single": times.samples["act_1"]})
    return {
        "figures": {
            "parameters": sum(bfm.num_parameters().values()),
            "torch_threads": torch.get_num_threads(),
            "load_s": load_s,
            "act_1_ms": 1e3 * times.median("act_1"),
            "act_256_ms": 1e3 * times.median("act_256"),
            f"backward_{backward_states}_states_s": times.median("backward"),
            "backward_states_per_s": backward_states / times.median("backward"),
        },
        "ratios": [
            per_obs.ratio("single", "batched", f"S-1 act time per observation: one alone / in a batch of {BATCH}")
        ],
        "samples": times.samples,
    }


if __name__ == "__main__":
    print(json.dumps(s1_model_figures(), indent=2))
