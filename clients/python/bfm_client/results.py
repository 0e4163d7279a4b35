"""Typed results: what each endpoint answers, with arrays as numpy (z and actions float32)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np


def _known(cls: type, payload: dict[str, Any]) -> dict[str, Any]:
    # A newer server may add fields: keep the ones this client knows, ignore the rest.
    names = {f.name for f in fields(cls)}
    return {k: v for k, v in payload.items() if k in names}


def f32(value: Any) -> np.ndarray:
    """A writable float32 copy (msgpack arrays arrive read-only over the message's bytes)."""
    return np.array(value, dtype=np.float32)


@dataclass(frozen=True)
class ModelInfo:
    """GET /model: the served model's dimensions, backend, checkpoint and the names it offers."""

    obs_dim: int
    action_dim: int
    z_dim: int
    seq_length: int
    control_dt: float
    backend: dict[str, Any] = field(default_factory=dict)
    checkpoint: dict[str, Any] = field(default_factory=dict)
    inference_buffer_size: int = 0
    rewards: list[str] = field(default_factory=list)
    reward_details: dict[str, Any] = field(default_factory=dict)
    poses: list[str] = field(default_factory=list)
    clips: list[str] = field(default_factory=list)
    inits: list[str] = field(default_factory=list)  # the backend's named initial states
    limits: dict[str, float] = field(default_factory=dict)

    @classmethod
    def parse(cls, payload: dict[str, Any]) -> ModelInfo:
        return cls(**_known(cls, payload))


@dataclass(frozen=True)
class ZResult:
    """A task latent: (z_dim,) for one task, or (steps, z_dim) for tracking (one z per control step)."""

    z: np.ndarray
    method: str | None = None
    num_samples: int | None = None
    source: str | None = None
    steps: int | None = None
    control_dt: float | None = None

    @classmethod
    def parse(cls, payload: dict[str, Any]) -> ZResult:
        return cls(**{**_known(cls, payload), "z": f32(payload["z"])})


@dataclass(frozen=True)
class Frame:
    """One control step of a server-side rollout; `time` in seconds since the start."""

    step: int
    time: float
    qpos: np.ndarray  # float64, the simulator's state
    action: np.ndarray  # float32, in [-1, 1]
    reward: float | None = None

    @classmethod
    def parse(cls, payload: dict[str, Any]) -> Frame:
        return cls(
            step=int(payload["step"]),
            time=float(payload["time"]),
            qpos=np.array(payload["qpos"], dtype=np.float64),
            action=f32(payload["action"]),
            reward=None if payload.get("reward") is None else float(payload["reward"]),
        )

    def to_json(self) -> dict[str, Any]:
        out = {
            "type": "frame",
            "step": self.step,
            "time": self.time,
            "qpos": self.qpos.tolist(),
            "action": self.action.tolist(),
        }
        return out if self.reward is None else {**out, "reward": self.reward}


@dataclass(frozen=True)
class Summary:
    """The last item of a rollout: how it ended (`done`, `unstable`, `cancelled` or `error`) and its return."""

    steps: int
    status: str
    wall_time_s: float = 0.0
    steps_per_s: float = 0.0
    total_reward: float | None = None
    detail: str | None = None

    @classmethod
    def parse(cls, payload: dict[str, Any]) -> Summary:
        return cls(**_known(cls, {**payload, "total_reward": payload.get("return")}))

    def to_json(self) -> dict[str, Any]:
        return {
            "type": "summary",
            "steps": self.steps,
            "return": self.total_reward,
            "wall_time_s": self.wall_time_s,
            "steps_per_s": self.steps_per_s,
            "status": self.status,
            "detail": self.detail,
        }
