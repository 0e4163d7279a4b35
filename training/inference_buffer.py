"""Build an inference buffer for a checkpoint by rolling its own policy out with random z, from both inits.

    python -m training.inference_buffer CHECKPOINT [--states 500000] [--episode-length 300] [--seed 0]

For checkpoints that come without one (a public Meta Motivo snapshot has no buffer in our format): episodes
alternate between the backend's `default` and `fall` inits, each with a fresh z uniform on the sphere and
the policy's exploration noise; an episode that turns unstable ends there. Every row is a transition's next
state: `qpos`, `qvel`, the `action` that led to it (HumEnv's ctrl) and its `observation`, written as
`inference_buffer.safetensors` beside the checkpoint, where the server finds it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import model
import sim

BUILD_INITS = ("default", "fall")


def build_inference_buffer(
    bfm: model.BFM, backend: sim.Backend, states: int, episode_length: int = 300, seed: int = 0, progress: bool = True
) -> dict[str, np.ndarray]:
    """`states` rows of policy rollouts (qpos, qvel, action, observation: each row the state reached)."""
    if states < 1 or episode_length < 1:
        raise ValueError(f"states and episode_length must be >= 1, got {states}, {episode_length}")
    if (backend.obs_dim, backend.action_dim) != (bfm.obs_dim, bfm.action_dim):
        raise ValueError(
            f"the model (obs {bfm.obs_dim}, action {bfm.action_dim}) does not fit backend {backend.spec()} "
            f"(obs {backend.obs_dim}, action {backend.action_dim})"
        )
    inits = [name for name in BUILD_INITS if name in backend.inits] or list(backend.inits[:1])
    generator = torch.Generator(device=bfm.device).manual_seed(seed)
    rows = {
        "qpos": np.empty((states, backend.nq), np.float32),
        "qvel": np.empty((states, backend.nv), np.float32),
        "action": np.empty((states, backend.action_dim), np.float32),
        "observation": np.empty((states, backend.obs_dim), np.float32),
    }
    filled, episode = 0, 0
    with tqdm(total=states, desc="inference buffer", unit="state", disable=not progress, mininterval=2) as bar:
        while filled < states:
            z = bfm.sample_z(1, generator=generator)
            obs = backend.reset(seed=seed + episode, init=inits[episode % len(inits)])
            episode += 1
            for _ in range(min(episode_length, states - filled)):
                action = bfm.act(obs, z, mean=False, generator=generator)[0].cpu().numpy()
                try:
                    obs = backend.step(action)
                except sim.SimulationError:
                    break
                qpos, qvel = backend.get_state()
                for key, value in zip(rows, (qpos, qvel, action, obs), strict=True):
                    rows[key][filled] = value
                filled += 1
                bar.update(1)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.inference_buffer", description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", type=Path, help="checkpoint folder (the buffer is written into it)")
    parser.add_argument("--states", type=int, default=500_000, help="rows to record (default 500000)")
    parser.add_argument("--episode-length", type=int, default=300, help="steps per episode (HumEnv's 300)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        bfm = model.load(args.checkpoint)
        backend = sim.make_backend(sim.checkpoint_backend_spec(bfm.metadata))
        rows = build_inference_buffer(bfm, backend, args.states, args.episode_length, args.seed)
    except (model.CheckpointError, ValueError, ImportError) as error:
        print(f"inference_buffer: {error}", file=sys.stderr)
        return 1
    print(model.save_inference_buffer(args.checkpoint, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
