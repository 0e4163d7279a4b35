"""Fixtures shared across test packages: a tiny but complete checkpoint (model, metadata, inference buffer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import model
import sim
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig

TINY_BACKEND = {"id": "dmc_humanoid", "actuation": "pd", "pd_scale": 0.15}
TINY_BUFFER_STATES = 300


def tiny_config() -> ModelConfig:
    """obs 67, action 21 (the suite humanoid), z 16, hidden 32: fast, but every part of the real layout."""
    return ModelConfig(
        obs_dim=67,
        action_dim=21,
        seq_length=8,
        archi=ArchiConfig(
            z_dim=16,
            f=ForwardConfig(hidden_dim=32, num_parallel=2),
            b=BackwardConfig(hidden_dim=32),
            actor=ActorConfig(hidden_dim=32),
        ),
    )


def collect_buffer(backend, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """States visited with uniform random actions, restarting from a random init every 50 steps or on instability."""
    rng = np.random.default_rng(seed)
    qpos, qvel, ctrl, action = [], [], [], []
    backend.reset(seed=seed, init="random")
    for t in range(n):
        a = rng.uniform(-1, 1, backend.action_dim)
        try:
            backend.step(a)
        except sim.SimulationError:
            backend.reset(init="random")
            backend.step(a)
        q, v = backend.get_state()
        qpos.append(q), qvel.append(v), ctrl.append(backend.ctrl), action.append(a)
        if t % 50 == 49:
            backend.reset(init="random")
    return {
        "qpos": np.array(qpos, np.float32),
        "qvel": np.array(qvel, np.float32),
        "ctrl": np.array(ctrl, np.float16),
        "action": np.array(action, np.float16),
    }


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A folder with config.json, model.safetensors, bfm_metadata.json and inference_buffer.safetensors."""
    folder = tmp_path_factory.mktemp("checkpoints") / "tiny"
    torch.manual_seed(0)
    config = tiny_config()
    networks = model.FBNetworks(config)
    backend = sim.make_backend(TINY_BACKEND)
    buffer = collect_buffer(backend, TINY_BUFFER_STATES)
    # Normaliser statistics of the buffer's observations, as training would leave them.
    obs = torch.from_numpy(
        backend.observations_from_states(buffer["qpos"].astype(np.float64), buffer["qvel"].astype(np.float64))
    )
    networks._obs_normalizer.running_mean.copy_(obs.mean(0))
    networks._obs_normalizer.running_var.copy_(obs.var(0) + 1e-3)
    model.BFM(config, networks, {"backend": backend.spec(), "note": "tiny synthetic test checkpoint"}).save(folder)
    model.save_inference_buffer(folder, buffer)
    return folder
