"""Motion clips: the `.npz` file format, a validating loader, resampling and observation sequences.

File format (`numpy.savez`, no pickles):
- `qpos`: float array (T, 28), the suite humanoid's generalised positions per frame (root position, root
  quaternion w-x-y-z, then the 21 hinge angles in radians, in the model's joint order);
- `fps`: scalar, frames per second (> 0);
- `qvel` (optional): float array (T, 27), MuJoCo generalised velocities (root angular velocity in the body
  frame); when absent, central finite differences of `qpos` (`mj_differentiatePos`) are used.
T >= 2. Shipped clips live in `sim/data/clips/` (made by `python -m sim.make_clips`). The same format holds
for any body with a free root (e.g. HumEnv's SMPL body: qpos (T, 76), qvel (T, 75)); `ClipLibrary` serves one
body's clips.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from sim.suite_model import kinematic_model

CLIP_DIR = Path(__file__).parent / "data" / "clips"


@dataclasses.dataclass(frozen=True)
class Clip:
    """A motion: qpos (T, nq), qvel (T, nv) and the frame rate."""

    qpos: np.ndarray
    qvel: np.ndarray
    fps: float
    name: str = ""
    model: mujoco.MjModel | None = dataclasses.field(default=None, repr=False, compare=False)  # None: the suite's

    def __len__(self) -> int:
        return self.qpos.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (len(self) - 1) / self.fps

    def resample(self, fps: float) -> Clip:
        """The clip at another frame rate over the same duration (linear joints, slerp root, re-differentiated)."""
        fps = _check_fps(fps)
        times = np.arange(0.0, self.duration + 1e-9, 1.0 / fps)
        src = np.arange(len(self)) / self.fps
        qpos = np.empty((len(times), self.qpos.shape[1]))
        for k in (*range(3), *range(7, self.qpos.shape[1])):
            qpos[:, k] = np.interp(times, src, self.qpos[:, k])
        i = np.clip(np.searchsorted(src, times, side="right") - 1, 0, len(self) - 2)
        frac = np.clip((times - src[i]) * self.fps, 0.0, 1.0)
        for t in range(len(times)):
            qpos[t, 3:7] = _slerp(self.qpos[i[t], 3:7], self.qpos[i[t] + 1, 3:7], frac[t])
        return clip_from_qpos(qpos, fps, name=self.name, model=self.model)

    def observations(self, env) -> np.ndarray:
        """The clip's observation sequence (T x obs_dim) under `env` (pure)."""
        return env.observations_from_states(self.qpos, self.qvel)

    def save(self, path: str | Path) -> None:
        """Write the clip in the documented format."""
        np.savez(path, qpos=self.qpos, qvel=self.qvel, fps=np.float64(self.fps))


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def _check_fps(fps) -> float:
    try:
        fps = float(np.asarray(fps).reshape(()))
    except (TypeError, ValueError):
        raise ValueError(f"fps must be a number, got {fps!r}") from None
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a finite number > 0, got {fps}")
    return fps


def finite_difference_qvel(qpos: np.ndarray, fps: float, model: mujoco.MjModel | None = None) -> np.ndarray:
    """Central differences of qpos (one-sided at the ends) as MuJoCo generalised velocities."""
    m = model or kinematic_model()
    T = len(qpos)
    qvel = np.zeros((T, m.nv))
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        if a != b:
            mujoco.mj_differentiatePos(m, qvel[t], (b - a) / fps, qpos[a], qpos[b])
    return qvel


def clip_from_qpos(
    qpos: np.ndarray,
    fps: float,
    qvel: np.ndarray | None = None,
    name: str = "",
    model: mujoco.MjModel | None = None,
) -> Clip:
    """A validated clip of `model`'s body (default: the suite humanoid); ValueError on wrong shapes, NaN/inf,
    fps <= 0 or a zero root quaternion."""
    m = model or kinematic_model()
    qpos = np.array(qpos, dtype=np.float64)
    fps = _check_fps(fps)
    if qpos.ndim != 2 or qpos.shape[1] != m.nq:
        raise ValueError(f"clip qpos must have shape (T, {m.nq}) for this body, got {qpos.shape}")
    if qpos.shape[0] < 2:
        raise ValueError(f"a clip needs at least 2 frames, got {qpos.shape[0]}")
    if not np.all(np.isfinite(qpos)):
        raise ValueError("clip qpos contains NaN or inf")
    norms = np.linalg.norm(qpos[:, 3:7], axis=1)
    if np.any(norms < 1e-6):
        raise ValueError("clip qpos has a zero root quaternion (columns 3:7)")
    qpos[:, 3:7] /= norms[:, None]
    if qvel is None:
        qvel = finite_difference_qvel(qpos, fps, m)
    else:
        qvel = np.array(qvel, dtype=np.float64)
        if qvel.shape != (qpos.shape[0], m.nv):
            raise ValueError(f"clip qvel must have shape ({qpos.shape[0]}, {m.nv}), got {qvel.shape}")
        if not np.all(np.isfinite(qvel)):
            raise ValueError("clip qvel contains NaN or inf")
    return Clip(qpos=qpos, qvel=qvel, fps=fps, name=name, model=model)


def clip_names() -> list[str]:
    """Names of the shipped clips."""
    return sorted(p.stem for p in CLIP_DIR.glob("*.npz"))


def load_clip(name_or_path: str | Path, model: mujoco.MjModel | None = None) -> Clip:
    """A shipped suite clip by name, or a clip file of `model`'s body by path; ValueError explains a bad file."""
    path = Path(name_or_path)
    if str(name_or_path) in clip_names():
        path = CLIP_DIR / f"{name_or_path}.npz"
    elif not path.is_file():
        raise ValueError(f"no clip named {str(name_or_path)!r} and no such file; shipped clips: {clip_names()}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as exc:  # zip, pickle or format errors all mean the same thing to the caller
        raise ValueError(f"{path}: not a readable .npz clip ({exc})") from exc
    missing = [k for k in ("qpos", "fps") if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing {missing}; a clip file holds qpos (T, nq), fps and optionally qvel")
    try:
        return clip_from_qpos(arrays["qpos"], arrays["fps"], arrays.get("qvel"), name=path.stem, model=model)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


class ClipLibrary:
    """One body's clips: those shipped in `directory` (None: none) and clips from frames."""

    def __init__(self, model: mujoco.MjModel, directory: Path | None = None) -> None:
        self._model = model
        self._directory = directory

    def names(self) -> list[str]:
        return [] if self._directory is None else sorted(p.stem for p in self._directory.glob("*.npz"))

    def load(self, name: str) -> Clip:
        """A shipped clip by name only (never a path: remote callers name clips); KeyError lists the names."""
        if name not in self.names():
            raise KeyError(f"unknown clip {name!r}; known clips: {self.names()}")
        return load_clip(self._directory / f"{name}.npz", self._model)

    def from_qpos(self, qpos: np.ndarray, fps: float, qvel: np.ndarray | None = None) -> Clip:
        return clip_from_qpos(qpos, fps, qvel, model=self._model)
