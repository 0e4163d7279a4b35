"""Writes the shipped motion clips (`sim/data/clips/*.npz`) by interpolating named poses under kinematics.

Run `python -m sim.make_clips` (deterministic). Each clip is keyframed joint angles (smoothstep between
keyframes), an optional root yaw, and every frame placed so its lowest geom touches the floor; 30 fps, no
qvel stored (the loader finite-differences it), so loading exercises both resampling and differentiation.
"""

from __future__ import annotations

import numpy as np

from sim.motions import CLIP_DIR, clip_from_qpos
from sim.poses import POSES, PoseDef, pose_qpos
from sim.suite_model import kinematic_model

FPS = 30.0
_SQUAT = {f"{s}_{j}": v for s in ("left", "right") for j, v in (("hip_y", -40), ("knee", -80), ("ankle_y", -40))}


def _wave(elbow: float) -> dict[str, float]:
    return {**POSES["wave"].joints, "right_elbow": elbow}


# name -> (keyframes of (time s, joint degrees), yaw degrees at the end)
CLIPS: dict[str, tuple[list[tuple[float, dict[str, float]]], float]] = {
    "squat": ([(0, {}), (1.2, _SQUAT), (1.8, _SQUAT), (3.0, {})], 0.0),
    "arm_wave": (
        [
            (0, {}),
            (0.8, _wave(-90)),
            (1.2, _wave(-40)),
            (1.6, _wave(-90)),
            (2.0, _wave(-40)),
            (2.4, _wave(-90)),
            (3.2, {}),
        ],
        0.0,
    ),
    "raise_arms": ([(0, {}), (1.0, POSES["arms_up"].joints), (2.0, POSES["arms_up"].joints), (3.0, {})], 0.0),
    "turn_in_place": ([(0, {}), (3.0, {})], 180.0),
}


def make_clip_qpos(keyframes: list[tuple[float, dict[str, float]]], yaw_end: float, fps: float = FPS) -> np.ndarray:
    """The qpos frames of a keyframed clip."""
    model = kinematic_model()
    joints = sorted({j for _, frame in keyframes for j in frame})
    times = np.array([t for t, _ in keyframes])
    values = np.array([[frame.get(j, 0.0) for j in joints] for _, frame in keyframes])
    frames = []
    for t in np.arange(0.0, times[-1] + 1e-9, 1.0 / fps):
        k = min(np.searchsorted(times, t, side="right") - 1, len(times) - 2)
        u = np.clip((t - times[k]) / (times[k + 1] - times[k]), 0, 1)
        u = u * u * (3 - 2 * u)
        angles = values[k] + u * (values[k + 1] - values[k])
        yaw = yaw_end * t / times[-1]
        qpos = pose_qpos(PoseDef(dict(zip(joints, angles, strict=True)), doc=""))
        half = np.deg2rad(yaw) / 2
        qpos[3:7] = [np.cos(half), 0, 0, np.sin(half)]  # every keyframe here is upright: the root only yaws
        frames.append(qpos)
    assert model.nq == frames[0].shape[0]
    return np.stack(frames)


def main() -> None:
    CLIP_DIR.mkdir(parents=True, exist_ok=True)
    for name, (keyframes, yaw) in CLIPS.items():
        clip = clip_from_qpos(make_clip_qpos(keyframes, yaw), FPS, name=name)
        path = CLIP_DIR / f"{name}.npz"
        np.savez(path, qpos=clip.qpos, fps=np.float64(FPS))
        print(f"{path}: {len(clip)} frames, {clip.duration:.1f} s")


if __name__ == "__main__":
    main()
