"""Named goal poses of HumEnv's SMPL body: joint angles (degrees) on its T-pose, placed on the floor.

The SMPL body faces world -y in HumEnv's T-pose, its left side at +x. Each joint has x, y, z hinges (about
the body's lateral, vertical and forward axes in the T-pose): `Hip_x` < 0 swings a leg forward, `Knee_x` > 0
bends a knee, `Shoulder_z` lowers (left < 0, right > 0) or raises an arm in the frontal plane. Every pose
here passes `sim.poses.validate_pose` on HumEnv's model (tested): joints in range, no two geoms
interpenetrating more than 1 cm, the lowest geom on the floor.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.poses import PoseDef


def _both_legs(hip_x: float, knee_x: float, ankle_x: float) -> dict[str, float]:
    return {
        f"{side}_{joint}": v
        for side in "LR"
        for joint, v in (("Hip_x", hip_x), ("Knee_x", knee_x), ("Ankle_x", ankle_x))
    }


def _both_arms(left_shoulder_z: float) -> dict[str, float]:
    """Both arms in the frontal plane, mirrored (the right joint's range mirrors the left's)."""
    return {"L_Shoulder_z": left_shoulder_z, "R_Shoulder_z": -left_shoulder_z}


SMPL_POSES: dict[str, PoseDef] = {
    "t_pose": PoseDef({}, "HumEnv's T-pose: standing, arms straight out to the sides"),
    "a_pose": PoseDef(_both_arms(-45), "standing, arms 45 degrees below the horizontal"),
    "arms_up": PoseDef(_both_arms(60), "standing, both arms raised above the head in a V"),
    "crouch": PoseDef(_both_legs(-70, 110, -40), "knees deeply bent, feet flat, torso upright"),
    "sit": PoseDef(_both_legs(-90, 0, 0), "sitting on the floor, legs straight ahead, torso upright"),
    "lie_back": PoseDef({}, "lying on the back, face up", roll=-90),
    "lie_front": PoseDef({}, "lying on the front, face down", roll=90),
}


def tpose_quat() -> np.ndarray:
    """The root orientation of HumEnv's T-pose (`humenv.reset.tpose`: Euler XYZ 90, 0, 0 degrees): upright."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.deg2rad([90.0, 0.0, 0.0]), "XYZ")
    return quat
