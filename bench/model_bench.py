"""In-process model figures at Meta Motivo S-1 sizes (z 256, hidden 1024, obs 358, action 69), random weights.

python -m bench.model_bench
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable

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


def _on_threads(threads: int, measure: Callable[[], float]) -> Callable[[], float]:
    def measured() -> float:
        before = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            return measure()
        finally:
            torch.set_num_threads(before)

    return measured


def s1_model_figures(calls: int = 5, rounds: int = 3, backward_states: int = 100_000) -> dict:
    """Load time, act on 1 and on 256 observations and B over `backward_states` states on one torch thread (as
    the server runs), and act on one observation with a thread per core, to show what that costs."""
    bfm = model.BFM(S1_CONFIG, model.FBNetworks(S1_CONFIG))
    with tempfile.TemporaryDirectory() as folder:
        model.save(bfm, folder)
        started = time.perf_counter()
        bfm = model.load(folder)
        load_s = time.perf_counter() - started
    obs = torch.randn(backward_states, bfm.obs_dim)
    z = bfm.sample_z(BATCH)
    cores = os.cpu_count() or 1

    def act_1() -> float:
        return mean_seconds(lambda: bfm.act(obs[:1], z[:1]), calls, warmup=1)

    measures = {
        "act_1": _on_threads(1, act_1),
        "act_256": _on_threads(1, lambda: mean_seconds(lambda: bfm.act(obs[:BATCH], z), calls, warmup=1)),
        "backward": _on_threads(1, lambda: mean_seconds(lambda: bfm.backward(obs), 1, warmup=0)),
    }
    if cores > 1:
        measures["act_1_all_cores"] = _on_threads(cores, act_1)
    times = Rounds.of(measures, rounds)
    per_obs = Rounds({"batched": [t / BATCH for t in times.samples["act_256"]], "single": times.samples["act_1"]})
    ratios = [per_obs.ratio("single", "batched", f"S-1 act time per observation: one alone / in a batch of {BATCH}")]
    if cores > 1:
        ratios.append(times.ratio("act_1_all_cores", "act_1", f"S-1 act time, 1 obs: {cores} torch threads / 1"))
    return {
        "figures": {
            "parameters": sum(bfm.num_parameters().values()),
            "load_s": load_s,
            "act_1_ms": 1e3 * times.median("act_1"),
            "act_256_ms": 1e3 * times.median("act_256"),
            f"backward_{backward_states}_states_s": times.median("backward"),
            "backward_states_per_s": backward_states / times.median("backward"),
        }
        | ({f"act_1_{cores}_threads_ms": 1e3 * times.median("act_1_all_cores")} if cores > 1 else {}),
        "ratios": ratios,
        "samples": times.samples,
    }


if __name__ == "__main__":
    print(json.dumps(s1_model_figures(), indent=2))
