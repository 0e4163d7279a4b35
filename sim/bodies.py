"""A MuJoCo humanoid's bodies as data: the root body, each geom's shape in its body's frame, body poses of states.

One description for everything that draws the body (the .rrd recordings, the playground page through
`GET /model/bodies`), read from any MjModel: nothing here knows the dm_control or the SMPL body's names.
Quaternions are MuJoCo's (w, x, y, z); lengths in metres; positions in the world frame, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

GEOM_KINDS = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}  # by MuJoCo's type number; meshes, height fields and the rest are left out: neither humanoid has any


@dataclass(frozen=True)
class Geom:
    """One drawable geom. `size` is MuJoCo's: radius (sphere); radius, half length (capsule, cylinder);
    half sizes (box, ellipsoid); half sizes, 0 for infinite (plane)."""

    name: str
    body: int  # 0: fixed to the world (the floor)
    kind: str  # a value of GEOM_KINDS
    size: np.ndarray  # (3,)
    pos: np.ndarray  # (3,) in the body's frame
    quat: np.ndarray  # (4,) w x y z, in the body's frame
    rgba: np.ndarray  # (4,) in [0, 1]


def root_body(model: mujoco.MjModel) -> int:
    """The body the humanoid hangs from: the first child of the world with a free joint (dm_control's `torso`,
    SMPL's `Pelvis`); body 1 in a model without one."""
    for joint in range(model.njnt):
        body = model.jnt_bodyid[joint]
        if model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE and model.body_parentid[body] == 0:
            return int(body)
    return 1


def geoms(model: mujoco.MjModel) -> list[Geom]:
    """Every drawable geom, in MuJoCo's order, with its material's colour where it has one."""
    out = []
    for g in range(model.ngeom):
        kind = GEOM_KINDS.get(int(model.geom_type[g]))
        if kind is None:
            continue
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
        out.append(
            Geom(
                name=model.geom(g).name or f"geom_{g}",
                body=int(model.geom_bodyid[g]),
                kind=kind,
                size=model.geom_size[g].copy(),
                pos=model.geom_pos[g].copy(),
                quat=model.geom_quat[g].copy(),
                rgba=np.clip(rgba, 0.0, 1.0),
            )
        )
    return out


class BodyPoses:
    """World poses of every body but the world for given qpos, from a scratch MjData of its own.

    Not thread-safe: one per thread (or per rollout)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._data = mujoco.MjData(model)

    def __call__(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xpos (nbody - 1, 3), xquat (nbody - 1, 4)) of one state; rows in body order from body 1."""
        self._data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self._data)
        return self._data.xpos[1:].copy(), self._data.xquat[1:].copy()

    def many(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xpos (T, nbody - 1, 3), xquat (T, nbody - 1, 4)) of T states."""
        n = self.model.nbody - 1
        xpos, xquat = np.empty((len(qpos), n, 3)), np.empty((len(qpos), n, 4))
        for t, q in enumerate(qpos):
            xpos[t], xquat[t] = self(q)
        return xpos, xquat
