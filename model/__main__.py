"""`python -m model info PATH` (architecture and sizes) and `python -m model check PATH` (run everything once)."""

from __future__ import annotations

import argparse
import sys
import time

import torch

from model.bfm import BFM
from model.checkpoint import CheckpointError, load


def info(bfm: BFM) -> None:
    a = bfm.config.archi
    print(f"obs_dim {bfm.obs_dim}  action_dim {bfm.action_dim}  z_dim {bfm.z_dim}  seq_length {bfm.seq_length}")
    print(f"B      hidden {a.b.hidden_dim} x {a.b.hidden_layers} layers, norm {a.b.norm}")
    print(f"F      {a.f.model}, hidden {a.f.hidden_dim} x {a.f.hidden_layers} layers, ensemble {a.f.num_parallel}")
    print(f"actor  {a.actor.model}, hidden {a.actor.hidden_dim} x {a.actor.hidden_layers} layers")
    counts = bfm.num_parameters()
    for name, count in counts.items():
        print(f"  {name:<18} {count:>12,d} parameters")
    print(f"  {'total':<18} {sum(counts.values()):>12,d} parameters")
    if bfm.metadata:
        print("metadata keys:", ", ".join(sorted(bfm.metadata)))


def check(bfm: BFM) -> None:
    generator = torch.Generator(device=bfm.device).manual_seed(0)
    obs = torch.randn(256, bfm.obs_dim, generator=generator, device=bfm.device)
    z = bfm.sample_z(256, generator=generator)
    action = torch.rand(256, bfm.action_dim, generator=generator, device=bfm.device) * 2 - 1
    calls = {
        "act (1 obs)": lambda: bfm.act(obs[:1], z[:1]),
        "act (256 obs)": lambda: bfm.act(obs, z),
        "act sampled (256 obs)": lambda: bfm.act(obs, z, mean=False, generator=generator),
        "backward (256 obs)": lambda: bfm.backward(obs),
        "forward (256 obs)": lambda: bfm.forward(obs, z, action),
        "q_value (256 obs)": lambda: bfm.q_value(obs, action, z, z[:1]),
        "infer_reward (256 samples)": lambda: bfm.infer_reward(obs, obs[:, 0]),
        "infer_reward weighted": lambda: bfm.infer_reward(obs, obs[:, 0], weighted=True),
        "infer_reward_lstsq": lambda: bfm.infer_reward_lstsq(obs, obs[:, 0]),
        "infer_goal (1 obs)": lambda: bfm.infer_goal(obs[:1]),
        "infer_tracking (256 frames)": lambda: bfm.infer_tracking(obs),
    }
    for name, call in calls.items():
        out = call()
        if not torch.isfinite(out).all():
            raise SystemExit(f"check failed: {name} returned non-finite values")
        start = time.perf_counter()
        for _ in range(5):
            call()
        print(f"{name:<30} {1e3 * (time.perf_counter() - start) / 5:8.3f} ms   -> {tuple(out.shape)}")
    print("check passed")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m model", description=__doc__)
    parser.add_argument("command", choices=["info", "check"])
    parser.add_argument("path", help="checkpoint folder (config.json + model.safetensors)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        bfm = load(args.path, device=args.device)
    except CheckpointError as error:
        sys.exit(f"error: {error}")
    if args.command == "info":
        info(bfm)
    else:
        check(bfm)


if __name__ == "__main__":
    main()
