"""Optional backend on HumEnv (Meta Motivo's environment: SMPL humanoid, obs 358, action 69, 30 Hz).

HumEnv is CC BY-NC 4.0 and installs from its public source only (github.com/facebookresearch/humenv); the
PyPI name `humenv` is an unrelated package, so availability means: `import humenv` works *and* it has
`make_humenv`. Nothing here is imported unless this backend is requested.
"""

from __future__ import annotations

import importlib
from typing import Any

import mujoco
import numpy as np

from sim.humanoid import SimulationError


def humenv_status() -> tuple[bool, str]:
    """(available, reason): whether the public HumEnv package is importable, and why not."""
    try:
        module = importlib.import_module("humenv")
    except ImportError as exc:
        return False, f"humenv is not installed ({exc}); install it from its public source, not PyPI"
    if not hasattr(module, "make_humenv"):
        return False, "the installed `humenv` has no make_humenv: it is the unrelated PyPI package"
    return True, "humenv available"


class HumEnvBackend:
    """The Humanoid protocol over one HumEnv instance (`make_humenv(num_envs=1, **kwargs)`)."""

    backend_id = "humenv"

    def __init__(self, **kwargs: Any):
        ok, reason = humenv_status()
        if not ok:
            raise ImportError(f"the humenv backend needs HumEnv: {reason}")
        import humenv

        self._kwargs = dict(kwargs)
        env, _ = humenv.make_humenv(num_envs=1, **kwargs)
        self._env = env
        self._u = env.unwrapped
        self.model: mujoco.MjModel = self._u.model
        self.data: mujoco.MjData = self._u.data
        self.nq, self.nv = self.model.nq, self.model.nv
        self.action_dim = int(np.prod(env.action_space.shape))
        self.control_dt = float(self.model.opt.timestep * getattr(self._u, "frame_skip", 1))
        self.body_names = [self.model.body(i).name for i in range(1, self.model.nbody)]
        self.obs_dim = int(self.observation().shape[0])

    def spec(self) -> dict[str, Any]:
        return {"id": self.backend_id, **self._kwargs}

    @staticmethod
    def _proprio(obs) -> np.ndarray:
        if isinstance(obs, dict):
            obs = obs["proprio"]
        return np.asarray(obs, dtype=np.float32).ravel()

    def reset(self, seed: int | None = None, init="default") -> np.ndarray:
        """`default`: HumEnv's own reset (its `state_init`); `(qpos, qvel)`: that state. Others: ValueError."""
        obs, _ = self._env.reset(seed=seed)
        if isinstance(init, tuple):
            self.set_state(*init)
            return self.observation()
        if init != "default":
            raise ValueError(
                f"the humenv backend supports init 'default' (HumEnv's state_init) or (qpos, qvel), got {init!r}"
            )
        return self._proprio(obs)

    def step(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_dim,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite array of shape ({self.action_dim},), got {a.shape}")
        before = [w.number for w in self.data.warning]
        obs, *_ = self._u.step(np.clip(a, -1, 1))
        raised = [mujoco.mjtWarning(i).name for i, w in enumerate(self.data.warning) if w.number > before[i]]
        if raised or not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            raise SimulationError(
                f"HumEnv simulation became unstable ({', '.join(raised) or 'non-finite state'}); reset it"
            )
        return self._proprio(obs)

    def observation(self) -> np.ndarray:
        return self._proprio(self._u.get_obs())

    @property
    def ctrl(self) -> np.ndarray:
        return self.data.ctrl.copy()

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos.copy(), self.data.qvel.copy()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(f"state must be qpos ({self.nq},) and qvel ({self.nv},), got {qpos.shape}, {qvel.shape}")
        self._u.set_physics(qpos=qpos, qvel=qvel, ctrl=self.data.ctrl.copy())

    def observation_from_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Pure: the running state (including time, ctrl and warm start) is restored afterwards."""
        d = self.data
        saved = (d.time, d.qpos.copy(), d.qvel.copy(), d.ctrl.copy(), d.act.copy(), d.qacc_warmstart.copy())
        try:
            self.set_state(qpos, qvel)
            return self.observation()
        finally:
            d.time, qp, qv, ctrl, act, warm = saved
            d.qpos[:], d.qvel[:], d.ctrl[:], d.act[:], d.qacc_warmstart[:] = qp, qv, ctrl, act, warm
            mujoco.mj_forward(self.model, d)

    def observations_from_states(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        return np.stack([self.observation_from_state(p, v) for p, v in zip(qpos, qvel, strict=True)])
