"""A replay buffer of transitions in preallocated numpy arrays, sampled as torch tensors without copies."""

from __future__ import annotations

import numpy as np
import torch


class ReplayBuffer:
    """A ring of transitions: obs, action, next_obs, and the next physics state (for relabelling later); and the
    z each was collected under where `dims` names a "z" (the discriminator's policy pairs)."""

    FIELDS = ("obs", "action", "next_obs", "next_qpos", "next_qvel", "ctrl")

    def __init__(self, capacity: int, dims: dict[str, int]) -> None:
        self.capacity = capacity
        self.fields = tuple(name for name in (*self.FIELDS, "z") if name in dims)
        self.arrays = {name: np.zeros((capacity, dims[name]), np.float32) for name in self.fields}
        self.size = 0
        self.cursor = 0

    def add(self, **batch: np.ndarray) -> None:
        n = len(batch["obs"])
        index = (self.cursor + np.arange(n)) % self.capacity
        for name in self.fields:
            self.arrays[name][index] = batch[name]
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, rng: np.random.Generator, fields=("obs", "action", "next_obs")) -> dict[str, torch.Tensor]:
        index = rng.integers(0, self.size, size=n)
        return {name: torch.from_numpy(self.arrays[name][index]) for name in fields}

    def state_dict(self) -> dict[str, np.ndarray]:
        """The filled part of every array (the ring's write cursor is saved beside it)."""
        return {name: array[: self.size] for name, array in self.arrays.items()}

    def load_state_dict(self, state: dict[str, np.ndarray], cursor: int) -> None:
        size = len(state["obs"])
        for name in self.fields:
            if name in state:  # a snapshot from before a field existed leaves it zero
                self.arrays[name][:size] = state[name]
        self.size, self.cursor = size, cursor
