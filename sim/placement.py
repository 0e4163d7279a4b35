"""Where a body is relative to the floor: the lowest point of its geoms, and a state lifted to stand on it.

Any MuJoCo model of a humanoid on a floor plane (the suite humanoid, HumEnv's SMPL body): capsules, spheres
and boxes exactly, other geoms by their bounding radius.
"""

from __future__ import annotations

import mujoco
import numpy as np

GROUND_CLEARANCE = 0.001  # m left between the lowest geom and the floor when a pose is placed


def lowest_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Height of the lowest point of any body geom (the floor plane and non-colliding geoms excluded)."""
    lowest = np.inf
    for g in range(model.ngeom):
        gtype = model.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_PLANE or (model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0):
            continue
        size = model.geom_size[g]
        centre_z = data.geom_xpos[g, 2]
        axes_z = data.geom_xmat[g, 6:9]  # world z of the geom's x, y, z axes
        if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = centre_z - abs(axes_z[2]) * size[1] - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            z = centre_z - size[0]
        elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
            z = centre_z - float(np.abs(axes_z) @ size)
        else:
            z = centre_z - model.geom_rbound[g]
        lowest = min(lowest, z)
    return float(lowest)


def place_on_ground(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray) -> np.ndarray:
    """`qpos` with the root height changed so that the lowest geom is GROUND_CLEARANCE above the floor."""
    qpos = np.array(qpos, dtype=np.float64)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    qpos[2] += GROUND_CLEARANCE - lowest_point(model, data)
    return qpos
