"""In-process model figures at Meta Motivo S-1 sizes (z 256, hidden 1024, obs 358, action 69), random weights.

    python -m bench.model_bench
"""

from __future__ import annotations

import json
import tempfile
import time

import torch

import model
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


def best_of(call, repeats: int) -> float:
    """The fastest of `repeats` timings in seconds: the least disturbed by a busy machine."""
    call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times)


def run() -> dict[str, float]:
    bfm = model.BFM(S1_CONFIG, model.FBNetworks(S1_CONFIG))
    with tempfile.TemporaryDirectory() as folder:
        bfm.save(folder)
        start = time.perf_counter()
        bfm = model.load(folder)
        load_s = time.perf_counter() - start
    obs = torch.randn(100_000, bfm.obs_dim)
    z = bfm.sample_z(256)
    single = best_of(lambda: bfm.act(obs[:1], z[:1]), 50)
    batch = best_of(lambda: bfm.act(obs[:256], z), 20)
    backward = best_of(lambda: bfm.backward(obs), 2)
    return {
        "parameters": sum(bfm.num_parameters().values()),
        "load_s": load_s,
        "act_1_ms": 1e3 * single,
        "act_256_ms": 1e3 * batch,
        "act_256_per_obs_vs_single": batch / 256 / single,
        "backward_100k_s": backward,
        "backward_states_per_s": 100_000 / backward,
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
