"""`RelabelBuffer`: a buffer's states as reward features and as B(s') rows, and z for any reward on them."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import torch

import model
import sim

CHUNK = 65_536  # states per B pass: bounds the activations' memory on large buffers
Method = Literal["plain", "weighted", "lstsq"]


class RelabelBuffer:
    """The states of an inference buffer, row-aligned as reward features and as B(s'); frozen once built.

    Nothing here changes after construction, so z depends only on (reward, method, ridge, rows): callers may
    cache answers (the service does).
    """

    def __init__(self, bfm: model.BFM, features: sim.Features, embeddings: torch.Tensor) -> None:
        if embeddings.shape != (len(features), bfm.z_dim):
            raise ValueError(f"embeddings: expected ({len(features)}, {bfm.z_dim}), got {tuple(embeddings.shape)}")
        self.bfm = bfm
        self.features = features  # N states: what the backend's rewards are computed from
        self.embeddings = embeddings  # N x z_dim: B(s') of the same states

    @classmethod
    def from_states(
        cls, bfm: model.BFM, backend: Any, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray | None = None
    ) -> RelabelBuffer:
        """One physics pass for the features and one chunked B pass over their observations."""
        features = backend.extract_features(qpos, qvel, ctrl)
        obs = features.observation()
        embeddings = torch.cat([bfm.backward(obs[i : i + CHUNK]) for i in range(0, len(obs), CHUNK)])
        return cls(bfm, features, embeddings)

    @classmethod
    def from_arrays(
        cls, bfm: model.BFM, backend: Any, arrays: Mapping[str, np.ndarray], rows: np.ndarray | None = None
    ) -> RelabelBuffer:
        """From `model.load_inference_buffer`'s arrays (`qpos`, `qvel`, optional `ctrl`), or the subset `rows`.

        A ValueError names the array whose shape does not fit the backend.
        """
        for key, width in {"qpos": backend.nq, "qvel": backend.nv}.items():
            array = arrays.get(key)
            if array is None or array.ndim != 2 or array.shape[1] != width:
                got = None if array is None else list(array.shape)
                raise ValueError(f"inference buffer '{key}' must be (N, {width}), got {got}")
        picked = {key: value if rows is None else value[rows] for key, value in arrays.items()}
        ctrl = picked.get("ctrl")
        return cls.from_states(
            bfm,
            backend,
            picked["qpos"].astype(np.float64),
            picked["qvel"].astype(np.float64),
            None if ctrl is None else ctrl.astype(np.float64),
        )

    def __len__(self) -> int:
        return self.embeddings.shape[0]

    def rows(self, num_samples: int | None = None, seed: int | None = None) -> np.ndarray | None:
        """The rows one inference uses: every row (None) or a sorted random subset, reproducible by seed (0)."""
        if num_samples is None or num_samples >= len(self):
            return None
        return np.sort(np.random.default_rng(seed or 0).choice(len(self), num_samples, replace=False))

    def rewards(self, reward: sim.Reward, rows: np.ndarray | None = None) -> np.ndarray:
        """The reward of each state (of `rows`), float32; a ValueError if any is not finite or all are zero."""
        features = self.features if rows is None else self.features[rows]
        values = reward(features).astype(np.float32)
        if not np.isfinite(values).all():
            raise ValueError(f"reward {reward.spec} is not finite on some buffer states")
        if not np.any(values):  # every method: a zero reward asks for nothing (lstsq would answer z = 0)
            raise ValueError(f"reward {reward.spec} is zero on every buffer state used, so it gives z no direction")
        return values

    def infer(
        self,
        reward: sim.Reward,
        method: Method = "plain",
        ridge: float = 1e-3,
        num_samples: int | None = None,
        seed: int | None = None,
    ) -> tuple[np.ndarray, int]:
        """z (z_dim,) for `reward` relabelling the buffer (or `num_samples` of its states), and the states used."""
        rows = self.rows(num_samples, seed)
        values = self.rewards(reward, rows)
        embeddings = self.embeddings if rows is None else self.embeddings[torch.from_numpy(rows)]
        if method == "lstsq":
            z = self.bfm.infer_reward_lstsq_from_embeddings(embeddings, values, ridge=ridge)
        else:
            z = self.bfm.infer_reward_from_embeddings(embeddings, values, weighted=method == "weighted")
        return z.detach().cpu().numpy(), len(values)
