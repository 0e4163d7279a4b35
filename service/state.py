"""Everything loaded once at start-up: the model, the backend, the inference buffer and its caches.

The buffer's B(s') and reward features are computed here, once, so that reward inference on the buffer is
a weighted sum over cached rows: no network pass and no physics per request.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import mujoco
import numpy as np
import torch

import model as bfm
import sim
from model.checkpoint import WEIGHTS_FILE
from service.errors import bad_input
from service.settings import Settings

T = TypeVar("T")

log = logging.getLogger("service")
CHUNK = 65_536  # buffer rows per B pass at start-up: bounds the activations' memory
PUBLIC_BACKEND = {"id": "humenv"}  # a public Meta Motivo checkpoint carries no metadata: its env is HumEnv


class StartupError(Exception):
    """The server cannot start; the message is one line for the operator."""


@dataclass
class BufferCache:
    """The inference buffer's next states as B(s') rows and as reward features, row-aligned."""

    embeddings: torch.Tensor  # N x z_dim
    features: sim.Features  # N states

    def __len__(self) -> int:
        return self.embeddings.shape[0]


class ServiceState:
    """The loaded resources and the one thread that runs inference and request-side sim conversions."""

    def __init__(self, settings: Settings, model: bfm.BFM, backend: Any, buffer: BufferCache | None, sha256: str):
        self.settings = settings
        self.model = model
        self.backend = backend  # for pure conversions (qpos -> obs); only the compute thread touches it
        self.buffer = buffer
        self.checkpoint_sha256 = sha256
        self.checkpoint_name = settings.checkpoint.resolve().name
        # One thread: the backend's scratch MjData is not thread-safe, and on a few cores a second inference
        # thread would only fight the first for them.
        self.compute = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bfm-compute")

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """`fn(*args)` on the compute thread; the model's ValueErrors (bad input it caught) become 422s."""
        try:
            return await asyncio.get_running_loop().run_in_executor(self.compute, fn, *args)
        except ValueError as error:
            raise bad_input(str(error)) from None

    def close(self) -> None:
        self.compute.shutdown(wait=True, cancel_futures=True)


def load_state(settings: Settings) -> ServiceState:
    """Load and check everything; any inconsistency is a StartupError naming the file or the mismatch."""
    started = time.perf_counter()
    # MuJoCo's default handler appends warnings to MUJOCO_LOG.TXT in the working directory; a server logs them.
    # (The backend still sees every warning through MjData.warning and reports the rollout as unstable.)
    mujoco.set_mju_user_warning(lambda message: log.warning("mujoco: %s", message))
    path = settings.checkpoint
    try:
        model = bfm.load(path, device=settings.device)
        arrays = bfm.load_inference_buffer(path)
    except bfm.CheckpointError as error:
        raise StartupError(f"cannot load checkpoint: {error}") from None
    except (RuntimeError, OSError) as error:
        raise StartupError(f"cannot load checkpoint {path}: {error}") from None
    spec = model.metadata.get("backend", PUBLIC_BACKEND)
    backend = _make_backend(spec, path)
    if (backend.obs_dim, backend.action_dim) != (model.obs_dim, model.action_dim):
        raise StartupError(
            f"checkpoint {path} does not match its backend {spec}: model obs/action dims "
            f"{model.obs_dim}/{model.action_dim}, backend {backend.obs_dim}/{backend.action_dim}"
        )
    buffer = None
    if arrays is not None and hasattr(backend, "extract_features"):  # relabelling needs reward features (not HumEnv)
        buffer = _cache_buffer(model, backend, arrays, path)
    # Start-up's big B pass used every core; serving's one-row passes are slower with intra-op threads.
    torch.set_num_threads(settings.torch_threads)
    state = ServiceState(settings, model, backend, buffer, _sha256(Path(path) / WEIGHTS_FILE))
    log.info(
        "loaded %s (z_dim %d, buffer %d states) in %.1f s",
        path,
        model.z_dim,
        0 if buffer is None else len(buffer),
        time.perf_counter() - started,
    )
    return state


def _make_backend(spec: Any, path: Path) -> Any:
    if not isinstance(spec, dict):
        raise StartupError(f"checkpoint {path}: metadata 'backend' must be an object, got {spec!r}")
    try:
        return sim.make_backend(spec)
    except ImportError as error:
        raise StartupError(f"checkpoint {path} needs backend {spec} which is not installed ({error})") from None
    except (ValueError, TypeError) as error:
        raise StartupError(f"checkpoint {path}: bad backend spec {spec}: {error}") from None


def _cache_buffer(model: bfm.BFM, backend: Any, arrays: dict[str, np.ndarray], path: Path) -> BufferCache:
    needed = {"qpos": backend.nq, "qvel": backend.nv}
    for key, width in needed.items():
        array = arrays.get(key)
        if array is None or array.ndim != 2 or array.shape[1] != width:
            got = None if array is None else list(array.shape)
            raise StartupError(f"checkpoint {path}: inference buffer '{key}' must be (N, {width}), got {got}")
    qpos, qvel = arrays["qpos"].astype(np.float64), arrays["qvel"].astype(np.float64)
    ctrl = arrays.get("ctrl")
    try:
        features = backend.extract_features(qpos, qvel, None if ctrl is None else ctrl.astype(np.float64))
        obs = features.observation()
        embeddings = torch.cat([model.backward(obs[i : i + CHUNK]) for i in range(0, len(obs), CHUNK)])
    except ValueError as error:
        raise StartupError(f"checkpoint {path}: inference buffer is unusable: {error}") from None
    return BufferCache(embeddings=embeddings, features=features)


def _sha256(file: Path) -> str:
    digest = hashlib.sha256()
    with open(file, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
