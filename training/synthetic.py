"""Random-weight checkpoints with a real inference buffer: complete in every part, quick to make.

For tests and benchmarks that need the whole checkpoint layout (model, metadata, buffer) without training.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

import model
import model.checkpoint
import sim
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig

SYNTHETIC_BACKEND = {"id": "dmc_humanoid", "actuation": "pd", "pd_scale": 0.15}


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


def humenv_config() -> ModelConfig:
    """HumEnv's sizes (obs 358, action 69), z 16, hidden 32: the public layout in miniature."""
    return dataclasses.replace(tiny_config(), obs_dim=358, action_dim=69)


def public_humenv_checkpoint(folder: str | Path, buffer_states: int = 240, seed: int = 0) -> Path:
    """A random-weight checkpoint in the public layout (no metadata of ours: HumEnv is implied) with a buffer
    recorded in HumEnv by its own policy (`training.inference_buffer`)."""
    from training.inference_buffer import build_inference_buffer

    folder = Path(folder)
    torch.manual_seed(seed)
    bfm = model.BFM(humenv_config(), model.FBNetworks(humenv_config()))
    model.save(bfm, folder)
    (folder / model.checkpoint.METADATA_FILE).unlink()
    backend = sim.make_backend(sim.checkpoint_backend_spec({}))
    rows = build_inference_buffer(bfm, backend, buffer_states, episode_length=60, seed=seed, progress=False)
    model.save_inference_buffer(folder, rows)
    return folder


def random_action_buffer(backend, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """States visited with uniform random actions, restarting from a random init every 50 steps or on instability."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {"qpos": [], "qvel": [], "ctrl": [], "action": []}
    backend.reset(seed=seed, init="random")
    for t in range(n):
        action = rng.uniform(-1, 1, backend.action_dim)
        try:
            backend.step(action)
        except sim.SimulationError:
            backend.reset(init="random")
            backend.step(action)
        qpos, qvel = backend.get_state()
        for key, value in zip(rows, (qpos, qvel, backend.ctrl, action), strict=True):
            rows[key].append(value)
        if t % 50 == 49:
            backend.reset(init="random")
    dtypes = {"qpos": np.float32, "qvel": np.float32, "ctrl": np.float16, "action": np.float16}
    return {key: np.array(values, dtypes[key]) for key, values in rows.items()}


def synthetic_checkpoint(
    folder: str | Path,
    config: ModelConfig | None = None,
    buffer_states: int = 300,
    backend_spec: dict | None = None,
    seed: int = 0,
) -> Path:
    """Write config.json, model.safetensors, bfm_metadata.json and inference_buffer.safetensors to `folder`."""
    folder = Path(folder)
    torch.manual_seed(seed)
    config = config or tiny_config()
    networks = model.FBNetworks(config)
    backend = sim.make_backend(backend_spec or SYNTHETIC_BACKEND)
    buffer = random_action_buffer(backend, buffer_states, seed)
    # Normaliser statistics of the buffer's observations, as training would leave them.
    obs = torch.from_numpy(
        backend.observations_from_states(buffer["qpos"].astype(np.float64), buffer["qvel"].astype(np.float64))
    )
    networks._obs_normalizer.running_mean.copy_(obs.mean(0))
    networks._obs_normalizer.running_var.copy_(obs.var(0) + 1e-3)
    model.save(
        model.BFM(config, networks, {"backend": backend.spec(), "note": "synthetic checkpoint, random weights"}), folder
    )
    model.save_inference_buffer(folder, buffer)
    return folder
