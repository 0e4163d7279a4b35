"""Named goal poses, defined by joint angles and a root orientation, placed on the floor; the suite's poses.

A pose is joint angles (degrees, unnamed joints 0), a root pitch/roll (degrees, about the world y / x axes,
applied to the body's base orientation) and `level_pelvis` (turn the root so the pelvis is upright, for poses
that bend at the abdomen). The root height is computed so the lowest geom sits 1 mm above the floor;
velocities are zero. `validate_pose` checks a state: no two geoms (body or floor) interpenetrate deeper than
1 cm, lowest geom on the floor, joints inside their ranges. `PoseLibrary` serves one body's named poses; the
suite humanoid's are `SUITE_POSES`, the SMPL body's are in `sim.smpl_poses`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from sim.placement import lowest_point, place_on_ground
from sim.suite_model import kinematic_model

MAX_PENETRATION = 0.01  # m
GROUND_TOLERANCE = 0.01  # m: the lowest geom is within this of the floor


def _both_arms(s1: float, s2: float, elbow: float) -> dict[str, float]:
    """Right arm angles and the mirrored left arm (the left arm's joint axes mirror the right's)."""
    return {
        "right_shoulder1": s1,
        "right_shoulder2": s2,
        "right_elbow": elbow,
        "left_shoulder1": -s1,
        "left_shoulder2": -s2,
        "left_elbow": elbow,
    }


def _both_legs(hip_y: float = 0, knee: float = 0, ankle_y: float = 0) -> dict[str, float]:
    return {
        "right_hip_y": hip_y,
        "right_knee": knee,
        "right_ankle_y": ankle_y,
        "left_hip_y": hip_y,
        "left_knee": knee,
        "left_ankle_y": ankle_y,
    }


@dataclasses.dataclass(frozen=True)
class PoseDef:
    joints: dict[str, float]  # degrees
    doc: str
    pitch: float = 0.0  # degrees about world y (positive tips the head forward)
    roll: float = 0.0  # degrees about world x
    level_pelvis: bool = False


ARMS_UP = _both_arms(-85, -10, -90)
T_POSE = _both_arms(-50, -35, -90)

POSES: dict[str, PoseDef] = {
    "standing": PoseDef({}, "the model's reference pose: upright, legs straight, forearms raised forward"),
    "t_pose": PoseDef(T_POSE, "standing, arms straight out to the sides at shoulder height"),
    "arms_up": PoseDef(ARMS_UP, "standing, both arms raised above the head in a V"),
    "wave": PoseDef({k: v for k, v in ARMS_UP.items() if k.startswith("right")}, "standing, right arm raised"),
    "crouch": PoseDef(_both_legs(-70, -110, -40), "knees deeply bent, feet flat, torso upright"),
    "sit": PoseDef({**_both_legs(-90, 0, 0), "abdomen_y": 10}, "sitting on the floor, legs straight ahead"),
    "lie_back": PoseDef({}, "lying on the back, face up", pitch=-90),
    "lie_front": PoseDef(_both_arms(-85, -10, -90), "lying on the front, face down, arms ahead", pitch=90),
    "kneel": PoseDef(_both_legs(0, -90, 40), "kneeling upright on both knees, shins on the floor"),
    "one_leg": PoseDef({"left_hip_y": -60, "left_knee": -90}, "standing on the right leg, left knee raised"),
    "lean_forward": PoseDef({"abdomen_y": -45}, "legs straight, upper body bent forward", level_pelvis=True),
}


def pose_names() -> list[str]:
    """Names of the suite humanoid's poses."""
    return sorted(POSES)


def _quat_from_rotvec(axis: np.ndarray, degrees: float) -> np.ndarray:
    half = np.deg2rad(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * np.asarray(axis, float)])


def pose_qpos(
    definition: PoseDef, model: mujoco.MjModel | None = None, base_quat: np.ndarray | None = None
) -> np.ndarray:
    """The placed qpos of a pose definition on `model` (default: the suite humanoid)."""
    m = model or kinematic_model()
    d = mujoco.MjData(m)
    qpos = m.qpos0.copy()
    for name, degrees in definition.joints.items():
        qpos[m.jnt_qposadr[m.joint(name).id]] = np.deg2rad(degrees)
    quat = np.empty(4)
    mujoco.mju_mulQuat(
        quat, _quat_from_rotvec([1, 0, 0], definition.roll), _quat_from_rotvec([0, 1, 0], definition.pitch)
    )
    if base_quat is not None:
        mujoco.mju_mulQuat(quat, quat.copy(), np.asarray(base_quat, np.float64))
    if definition.level_pelvis:
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        pelvis = np.empty(4)
        mujoco.mju_negQuat(pelvis, d.xquat[m.body("pelvis").id])
        mujoco.mju_mulQuat(quat, quat.copy(), pelvis)
    qpos[3:7] = quat
    return place_on_ground(m, d, qpos)


class PoseLibrary:
    """One body's named poses: placed once on first use, served as copies."""

    def __init__(
        self,
        model: Callable[[], mujoco.MjModel],
        definitions: dict[str, PoseDef],
        base_quat: np.ndarray | None = None,
    ) -> None:
        self._model = model  # called lazily: building a body model costs time at import
        self.definitions = definitions
        self._base_quat = base_quat
        self._placed: dict[str, np.ndarray] = {}

    def names(self) -> list[str]:
        return sorted(self.definitions)

    def get(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of a named pose (zero velocity); KeyError lists the names."""
        if name not in self.definitions:
            raise KeyError(f"unknown pose {name!r}; known poses: {self.names()}")
        if name not in self._placed:
            self._placed[name] = pose_qpos(self.definitions[name], self._model(), self._base_quat)
        return self._placed[name].copy(), np.zeros(self._model().nv)

    def validate(self, qpos: np.ndarray) -> list[str]:
        return validate_pose(qpos, self._model())


SUITE_POSES = PoseLibrary(kinematic_model, POSES)


def get_pose(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of a named suite pose (zero velocity); KeyError lists the names."""
    return SUITE_POSES.get(name)


def validate_pose(qpos: np.ndarray, model: mujoco.MjModel | None = None) -> list[str]:
    """Problems with a static state (empty when valid): shape, joint ranges, penetration, floor contact."""
    m = model or kinematic_model()
    qpos = np.asarray(qpos, np.float64)
    if qpos.shape != (m.nq,):
        return [f"qpos must have shape ({m.nq},), got {qpos.shape}"]
    if not np.all(np.isfinite(qpos)):
        return ["qpos contains NaN or inf"]
    problems = []
    for j in range(1, m.njnt):
        if not m.jnt_limited[j]:
            continue
        value, (lo, hi) = qpos[m.jnt_qposadr[j]], m.jnt_range[j]
        if not lo - 1e-6 <= value <= hi + 1e-6:  # float32 round-off of angles at a limit
            problems.append(
                f"joint {m.joint(j).name} = {np.rad2deg(value):.1f} deg outside "
                f"[{np.rad2deg(lo):.1f}, {np.rad2deg(hi):.1f}]"
            )
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    problems.extend(
        f"geoms {m.geom(c.geom1).name} and {m.geom(c.geom2).name} penetrate by {-c.dist * 100:.1f} cm"
        for c in d.contact[: d.ncon]
        if -c.dist > MAX_PENETRATION
    )
    lowest = lowest_point(m, d)
    if not -MAX_PENETRATION <= lowest <= GROUND_TOLERANCE:
        problems.append(f"lowest geom at {lowest * 100:.1f} cm, not on the floor")
    return problems
