"""What a training step costs on this CPU, at the default training sizes, on one torch thread (as runs train).

python -m bench.train_bench [--rounds 3] [--calls 20]

Variants take turns in rounds (bench.timing); the report is ratios against one eager update at batch 256:
a batch of 512, the networks under `torch.compile`, and one batched step of the 16 simulators.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from bench.timing import Rounds
from training.buffer import ReplayBuffer
from training.collect import Collector
from training.config import TrainConfig
from training.fb import FBAgent


def _filled_buffer(cfg: TrainConfig, collector: Collector) -> ReplayBuffer:
    buffer = collector.new_buffer(10_000)
    while buffer.size < 2_000:
        collector.step(None, lambda n: torch.zeros(n, cfg.z_dim), buffer)
    return buffer


def _compiled(agent: FBAgent) -> FBAgent:
    """The same agent with its three networks under torch.compile (parameters shared, optimisers unchanged)."""
    nets = agent.networks
    for name in ("_forward_map", "_backward_map", "_actor"):
        setattr(nets, name, torch.compile(getattr(nets, name)))
    return agent


def measure(rounds: int, calls: int) -> dict:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    cfg = TrainConfig(bc_coef=0.0, motion_z_ratio=0.0)  # the prior's BC batch adds the same to every variant
    collector = Collector(cfg, rng)
    buffer = _filled_buffer(cfg, collector)
    env = collector.env
    eager = FBAgent(cfg, env.obs_dim, env.action_dim)
    compiled = _compiled(FBAgent(cfg, env.obs_dim, env.action_dim))
    batch_256 = buffer.sample(256, rng)
    batch_512 = buffer.sample(512, rng)
    variants = {
        "update_256": lambda: eager.update(batch_256, None, rng),
        "update_512": lambda: eager.update(batch_512, None, rng),
        "update_256_compiled": lambda: compiled.update(batch_256, None, rng),
        "env_step_16": lambda: collector.step(eager.act, lambda n: torch.zeros(n, cfg.z_dim), buffer),
    }
    # Each network meets several graphs (grad on and off, batch and single rows): let every one compile, untimed.
    torch._dynamo.config.recompile_limit = 64
    for _ in range(20):
        compiled.update(batch_256, None, rng)
    timed = Rounds.timed(variants, calls=calls, rounds=rounds, warmup=3)
    base = "update_256"
    return {
        "seconds": {name: timed.median(name) for name in variants},
        "ratios": [
            timed.ratio("update_512", base, "one update at batch 512 / at batch 256 (per-sample cost: half this)"),
            timed.ratio("update_256_compiled", base, "one update, networks under torch.compile / eager"),
            timed.ratio("env_step_16", base, "one step of 16 simulators acting with pi / one update"),
        ],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.train_bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--calls", type=int, default=20)
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.rounds, args.calls), indent=2))


if __name__ == "__main__":
    main()
