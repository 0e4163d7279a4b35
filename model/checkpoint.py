"""Checkpoint folders: the public Meta Motivo layout (config.json + model.safetensors) plus our metadata.

Loading is strict about what inference needs and lenient about the rest: every key of B, F, the actor and the
normaliser must be present with its exact shape; training-only keys (`_critic.*`, `_discriminator.*`,
`_target_*`) are skipped. Every failure raises one `CheckpointError` that names the file or key.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from model.bfm import BFM
from model.config import ConfigError, ModelConfig
from model.networks import FBNetworks

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
METADATA_FILE = "bfm_metadata.json"  # ours: backend, control rate, training run, scores; absent in public folders
BUFFER_FILE = "inference_buffer.safetensors"  # ours: training states for reward relabelling; optional
INFERENCE_PREFIXES = ("_backward_map.", "_forward_map.", "_actor.", "_obs_normalizer.")


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be loaded; the message names the file or key at fault."""


def load(path: str | Path, device: str | torch.device = "cpu") -> BFM:
    """Load a frozen model from a checkpoint folder (public Meta Motivo layout, optionally with our metadata)."""
    folder = Path(path)
    if not folder.is_dir():
        raise CheckpointError(f"{folder}: not a checkpoint folder (expected {CONFIG_FILE} and {WEIGHTS_FILE} in it)")
    try:
        config = ModelConfig.from_dict(_read_json(folder / CONFIG_FILE), source=str(folder / CONFIG_FILE))
    except ConfigError as error:
        raise CheckpointError(str(error)) from None
    metadata = _read_json(folder / METADATA_FILE) if (folder / METADATA_FILE).is_file() else {}
    networks = FBNetworks(config)
    state = _read_weights(folder / WEIGHTS_FILE)
    _load_strict(networks, state, folder / WEIGHTS_FILE)
    return BFM(config, networks.to(device), metadata)


def save(model: BFM, path: str | Path) -> Path:
    """Write `model` so that `load(path)` gives back the same config, weights and metadata, bit for bit."""
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.networks.state_dict().items()}
    _write_atomic(folder / WEIGHTS_FILE, lambda tmp: save_file(state, str(tmp), metadata={"format": "pt"}))
    _write_atomic(folder / CONFIG_FILE, lambda tmp: tmp.write_text(json.dumps(model.config.to_dict(), indent=2)))
    _write_atomic(folder / METADATA_FILE, lambda tmp: tmp.write_text(json.dumps(model.metadata, indent=2)))
    return folder


def save_inference_buffer(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Store named arrays (e.g. qpos, qvel, ctrl, action of training states) beside a checkpoint."""
    file = Path(path) / BUFFER_FILE
    tensors = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}
    _write_atomic(file, lambda tmp: save_file(tensors, str(tmp)))
    return file


def load_inference_buffer(path: str | Path) -> dict[str, np.ndarray] | None:
    """The arrays of `save_inference_buffer`, or None where the checkpoint has no buffer (public folders)."""
    file = Path(path) / BUFFER_FILE
    if not file.is_file():
        return None
    return {k: v.numpy() for k, v in _read_weights(file).items()}


def _write_atomic(target: Path, write) -> None:
    # A crash mid-write must never leave a half-written checkpoint where a good one was.
    tmp = target.with_name(target.name + ".tmp")
    write(tmp)
    tmp.replace(target)


def _read_json(file: Path) -> dict[str, Any]:
    if not file.is_file():
        raise CheckpointError(f"{file}: file is missing")
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{file}: cannot read JSON ({error})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{file}: expected a JSON object at the top level")
    return data


def _read_weights(file: Path) -> dict[str, torch.Tensor]:
    if not file.is_file():
        raise CheckpointError(f"{file}: file is missing")
    try:
        return load_file(str(file))
    except (SafetensorError, OSError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"{file}: not a readable safetensors file ({error})") from None


def _load_strict(networks: FBNetworks, state: dict[str, torch.Tensor], file: Path) -> None:
    expected = networks.state_dict()
    needed = {k: v for k, v in state.items() if k.startswith(INFERENCE_PREFIXES)}
    for key, tensor in expected.items():
        if key not in needed:
            raise CheckpointError(f"{file}: missing key {key!r} (shape {tuple(tensor.shape)})")
        if needed[key].shape != tensor.shape:
            raise CheckpointError(
                f"{file}: key {key!r} has shape {tuple(needed[key].shape)}, the config expects {tuple(tensor.shape)}"
            )
    unexpected = sorted(set(needed) - set(expected))
    if unexpected:
        raise CheckpointError(f"{file}: keys the config does not describe, e.g. {unexpected[:3]}")
    networks.load_state_dict(needed, strict=True)
