"""Physical features of many humanoid states as arrays: the one physics pass that rewards and observations share.

A state's features are read after MuJoCo's position and velocity stages (`mj_kinematics`, `mj_comPos`,
`mj_comVel`, `mj_subtreeVel`: the part of `mj_forward` that observations and rewards depend on; contacts and
accelerations are not needed), once per state. Everything else (rewards, suite observations) is numpy over
the resulting arrays, so relabelling a buffer with a new reward never calls the physics again.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

# Bodies whose world positions are kept, in this order (the suite's extremities use hands then feet per side).
TRACKED_BODIES = ("torso", "head", "pelvis", "left_hand", "right_hand", "left_foot", "right_foot")


@dataclasses.dataclass(frozen=True)
class Features:
    """Per-state physical features of N humanoid states (float64 arrays, world frame, metres, m/s, rad/s).

    Stored fields are the minimum needed; derived quantities are properties (computed on access).
    """

    qpos: np.ndarray  # N x nq
    qvel: np.ndarray  # N x nv
    ctrl: np.ndarray  # N x nu: the suite-equivalent control in [-1, 1] (zeros where unknown)
    body_pos: np.ndarray  # N x len(TRACKED_BODIES) x 3: world positions of TRACKED_BODIES
    torso_xmat: np.ndarray  # N x 9: torso orientation matrix, row-major (as MuJoCo's xmat)
    com_pos: np.ndarray  # N x 3: centre of mass of the whole body (subtree of the torso)
    com_vel: np.ndarray  # N x 3: linear velocity of the centre of mass

    def __post_init__(self) -> None:
        n = self.qpos.shape[0]
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, np.ndarray) or value.shape[:1] != (n,):
                raise ValueError(
                    f"Features.{field.name} must be an array with {n} rows, got {getattr(value, 'shape', type(value))}"
                )

    def __len__(self) -> int:
        return self.qpos.shape[0]

    def body(self, name: str) -> np.ndarray:
        """World positions (N x 3) of one of TRACKED_BODIES."""
        try:
            return self.body_pos[:, TRACKED_BODIES.index(name)]
        except ValueError:
            raise KeyError(f"body {name!r} is not tracked; tracked bodies: {list(TRACKED_BODIES)}") from None

    @property
    def head_height(self) -> np.ndarray:
        """Height of the head body's origin (the suite's `head_height`)."""
        return self.body_pos[:, 1, 2]

    @property
    def torso_height(self) -> np.ndarray:
        """Height of the torso (root) body's origin."""
        return self.body_pos[:, 0, 2]

    @property
    def pelvis_height(self) -> np.ndarray:
        """Height of the pelvis body's origin."""
        return self.body_pos[:, 2, 2]

    @property
    def left_hand_height(self) -> np.ndarray:
        return self.body_pos[:, 3, 2]

    @property
    def right_hand_height(self) -> np.ndarray:
        return self.body_pos[:, 4, 2]

    @property
    def torso_upright(self) -> np.ndarray:
        """z-projection of the torso's z-axis (the suite's `torso_upright`, 1 when upright)."""
        return self.torso_xmat[:, 8]

    @property
    def torso_vertical(self) -> np.ndarray:
        """The world z-axis in the torso frame, N x 3 (the suite's `torso_vertical_orientation`)."""
        return self.torso_xmat[:, 6:9]

    @property
    def torso_facing_up(self) -> np.ndarray:
        """z-component of the torso's forward (x) axis: +1 when lying face up, -1 face down."""
        return self.torso_xmat[:, 6]

    @property
    def heading(self) -> np.ndarray:
        """Unit forward direction of the torso in the ground plane, N x 2 (x-axis projected; (1, 0) if vertical)."""
        forward = self.torso_xmat[:, [0, 3]]  # world x, y of the torso's x-axis
        norm = np.linalg.norm(forward, axis=1, keepdims=True)
        return np.where(norm > 1e-6, forward / np.maximum(norm, 1e-6), np.array([1.0, 0.0]))

    @property
    def angular_velocity(self) -> np.ndarray:
        """Angular velocity of the torso in the world frame, N x 3 (the free joint's is in the body frame)."""
        rot = self.torso_xmat.reshape(-1, 3, 3)
        return np.einsum("nij,nj->ni", rot, self.qvel[:, 3:6])

    @property
    def yaw_rate(self) -> np.ndarray:
        """Rotation rate about the world vertical, rad/s (positive counter-clockwise seen from above)."""
        return self.angular_velocity[:, 2]

    @property
    def extremities(self) -> np.ndarray:
        """Hands and feet relative to the torso, in the torso frame, N x 12 (the suite's `extremities`)."""
        rot = self.torso_xmat.reshape(-1, 3, 3)
        rel = self.body_pos[:, [3, 5, 4, 6]] - self.body_pos[:, :1]  # left hand, left foot, right hand, right foot
        return np.einsum("nki,nij->nkj", rel, rot).reshape(-1, 12)

    def observation(self) -> np.ndarray:
        """The dm_control suite humanoid observation (N x 67, float32), in the suite's order."""
        return np.concatenate(
            [
                self.qpos[:, 7:],  # joint_angles 21
                self.head_height[:, None],  # head_height 1
                self.extremities,  # extremities 12
                self.torso_vertical,  # torso_vertical 3
                self.com_vel,  # com_velocity 3
                self.qvel,  # velocity 27
            ],
            axis=1,
        ).astype(np.float32)

    def __getitem__(self, index) -> Features:
        """Rows of these features (an int keeps a batch of one)."""
        if isinstance(index, (int, np.integer)):
            index = slice(index, index + 1 if index != -1 else None)
        return Features(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})


_FIELDS = tuple(f.name for f in dataclasses.fields(Features))


def features_to_arrays(feats: Features) -> dict[str, np.ndarray]:
    """The stored fields of `feats` as a dict of arrays (for np.savez or a cache)."""
    return {name: getattr(feats, name) for name in _FIELDS}


def features_from_arrays(arrays: dict[str, np.ndarray]) -> Features:
    """Inverse of `features_to_arrays`; raises ValueError naming missing or unknown keys."""
    keys = set(arrays)
    missing, extra = sorted(set(_FIELDS) - keys), sorted(keys - set(_FIELDS))
    if missing or extra:
        raise ValueError(f"features arrays: missing {missing}, unknown {extra}; expected exactly {list(_FIELDS)}")
    return Features(**{name: np.asarray(arrays[name], dtype=np.float64) for name in _FIELDS})


def concatenate_features(parts: list[Features]) -> Features:
    """Features of several batches stacked in order."""
    return Features(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in _FIELDS})


class FeatureReader:
    """Reads Features from an MjData of the humanoid model (ids looked up once)."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.body_ids = np.array([model.body(name).id for name in TRACKED_BODIES])
        self.torso_id = model.body("torso").id

    def read(self, data: mujoco.MjData, ctrl: np.ndarray | None = None) -> Features:
        """Features of `data` as it stands (position and velocity stages must be current)."""
        return Features(
            qpos=data.qpos[None].copy(),
            qvel=data.qvel[None].copy(),
            ctrl=np.zeros((1, self.model.nu)) if ctrl is None else np.asarray(ctrl, np.float64).reshape(1, -1).copy(),
            body_pos=data.xpos[self.body_ids][None],
            torso_xmat=data.xmat[self.torso_id][None].copy(),
            com_pos=data.subtree_com[self.torso_id][None].copy(),
            com_vel=data.subtree_linvel[self.torso_id][None].copy(),
        )

    def batch(self, data: mujoco.MjData, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray | None) -> Features:
        """Features of N states, computed in `data` (a scratch MjData: its state is overwritten)."""
        m = self.model
        qpos = _as_batch(qpos, m.nq, "qpos")
        qvel = _as_batch(qvel, m.nv, "qvel")
        n = qpos.shape[0]
        if qvel.shape[0] != n:
            raise ValueError(f"qpos has {n} rows but qvel has {qvel.shape[0]}")
        if ctrl is None:
            ctrl = np.zeros((n, m.nu))
        else:
            ctrl = _as_batch(ctrl, m.nu, "ctrl")
            if ctrl.shape[0] != n:
                raise ValueError(f"qpos has {n} rows but ctrl has {ctrl.shape[0]}")
        body_pos = np.empty((n, len(self.body_ids), 3))
        torso_xmat = np.empty((n, 9))
        com_pos = np.empty((n, 3))
        com_vel = np.empty((n, 3))
        ids, torso = self.body_ids, self.torso_id
        for i in range(n):
            data.qpos[:] = qpos[i]
            data.qvel[:] = qvel[i]
            mujoco.mj_kinematics(m, data)
            mujoco.mj_comPos(m, data)
            mujoco.mj_comVel(m, data)
            mujoco.mj_subtreeVel(m, data)
            body_pos[i] = data.xpos[ids]
            torso_xmat[i] = data.xmat[torso]
            com_pos[i] = data.subtree_com[torso]
            com_vel[i] = data.subtree_linvel[torso]
        return Features(
            qpos=qpos.copy(),
            qvel=qvel.copy(),
            ctrl=ctrl.copy(),
            body_pos=body_pos,
            torso_xmat=torso_xmat,
            com_pos=com_pos,
            com_vel=com_vel,
        )


def _as_batch(x: np.ndarray, width: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    return x


def extract_features(env: Any, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray | None = None) -> Features:
    """Features of N states (qpos N x nq, qvel N x nv, ctrl N x nu or None for zeros) of `env`'s model.

    Uses a scratch MjData: `env`'s own simulation is not disturbed. `ctrl` is the suite-equivalent control
    (what `env.ctrl` returns), used only by rewards with a control term (`stand`, `walk`, `run`).
    """
    return env.extract_features(qpos, qvel, ctrl)
