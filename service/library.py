"""The named things a request may ask for (rewards, poses, clips), looked up in sim/ with 4xx-ready errors.

Names only: a clip name is never treated as a path (sim's `load_clip` also opens files, which a remote
caller must not be able to do).
"""

from __future__ import annotations

from typing import Any

import numpy as np

import sim
from service.errors import bad_input
from service.schemas import INIT_NAMES
from sim import motions


def reward(spec: dict, backend: Any) -> sim.Reward:
    """The reward `spec` names, if `backend` can compute it (rewards are read from its reward features)."""
    if not hasattr(backend, "features"):
        raise bad_input(
            f"backend {backend.spec()['id']!r} computes no reward features, so named rewards ('reward', 'score') "
            "are not available on it; give z, a goal, a motion or your own reward samples"
        )
    try:
        return sim.parse_reward(spec)
    except (ValueError, TypeError, KeyError, RecursionError) as error:
        raise bad_input(str(error).strip("\"'")) from None


def offered(backend: Any) -> dict[str, list[str]]:
    """The names a request may use on `backend`: rewards, poses, clips and named initial states."""
    dmc = backend.spec()["id"] == "dmc_humanoid"  # the library's poses and clips are dm_control states
    return {
        "rewards": sim.reward_names(),
        "poses": pose_names() if dmc else [],
        "clips": clip_names() if dmc else [],
        "inits": list(INIT_NAMES),
    }


def pose_names() -> list[str]:
    return list(sim.pose_names())


def pose(name: str) -> tuple[np.ndarray, np.ndarray]:
    if name not in pose_names():
        raise bad_input(f"unknown pose {name!r}; known poses: {pose_names()}")
    return sim.get_pose(name)


def clip_names() -> list[str]:
    return list(motions.clip_names())


def clip(name: str) -> motions.Clip:
    if name not in clip_names():
        raise bad_input(f"unknown clip {name!r}; known clips: {clip_names()}")
    return motions.load_clip(name)


def clip_from_qpos(qpos: np.ndarray, fps: float) -> motions.Clip:
    try:
        return motions.clip_from_qpos(qpos, fps)
    except ValueError as error:
        raise bad_input(f"tracking.qpos: {error}") from None
