"""Online data collection: a set of simulators stepped together, acting with pi(s, z) for sampled z.

Each env holds its z for `z_resample_steps` steps, explores with smooth (AR(1)) Gaussian noise of the std and
clip the FB target and actor losses use (`actor_std`, `noise_clip`: the data then cover the actions F is asked
about), and restarts
from a mix of start states. An episode from `default` or `fall` ends once the head drops below
`fall_head_height`, so falls do not flood the buffer with lying states; one from `random` (the suite's fallen
reset, dropped from 1.5 m) runs its full length: it is the data for getting up.
"""

from __future__ import annotations

import numpy as np
import torch

import sim
from training.buffer import ReplayBuffer
from training.config import TrainConfig


class Collector:
    def __init__(self, cfg: TrainConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.envs = [sim.make_backend(backend_spec(cfg)) for _ in range(cfg.num_envs)]
        self.obs = np.zeros((cfg.num_envs, self.envs[0].obs_dim), np.float32)
        self.noise = np.zeros((cfg.num_envs, self.envs[0].action_dim), np.float32)
        self.z = torch.zeros(cfg.num_envs, cfg.z_dim)
        self.steps = np.zeros(cfg.num_envs, int)
        self.ends_on_fall = np.zeros(cfg.num_envs, bool)
        self.episodes = 0
        self.falls = 0
        for i in range(cfg.num_envs):
            self._reset(i)

    def new_buffer(self, capacity: int) -> ReplayBuffer:
        """An empty buffer with room for what `step` records from these envs."""
        env = self.envs[0]
        return ReplayBuffer(
            capacity,
            {
                "obs": env.obs_dim,
                "next_obs": env.obs_dim,
                "action": env.action_dim,
                "ctrl": env.nu,
                "next_qpos": env.nq,
                "next_qvel": env.nv,
            },
        )

    def _reset(self, i: int) -> None:
        names, weights = zip(*self.cfg.init_mix.items(), strict=True)
        init = self.rng.choice(names, p=np.asarray(weights) / sum(weights))
        self.obs[i] = self.envs[i].reset(seed=int(self.rng.integers(2**31)), init=str(init))
        # By the kind of start, not the head's height at reset: a `random` start is dropped from 1.5 m.
        self.ends_on_fall[i] = init != "random"
        self.steps[i] = 0
        self.noise[i] = self.cfg.actor_std * self.rng.standard_normal(self.noise.shape[1])  # stationary from the start
        self.episodes += 1

    def step(self, policy, sample_z, buffer: ReplayBuffer) -> None:
        """One step of every env; `policy(obs, z) -> actions` (None: uniform random), `sample_z(n) -> z`."""
        cfg = self.cfg
        stale = np.flatnonzero(self.steps % cfg.z_resample_steps == 0)
        if len(stale):
            self.z[stale] = sample_z(len(stale))
        if policy is None:
            action = self.rng.uniform(-1, 1, size=self.noise.shape).astype(np.float32)
        else:
            rho = cfg.explore_smoothing
            self.noise = rho * self.noise + np.sqrt(1 - rho**2) * cfg.actor_std * self.rng.standard_normal(
                self.noise.shape, dtype=np.float32
            )
            noise = np.clip(self.noise, -cfg.noise_clip, cfg.noise_clip)
            action = np.clip(policy(self.obs, self.z) + noise, -1.0, 1.0)
        batch = {name: [] for name in ReplayBuffer.FIELDS}
        for i, env in enumerate(self.envs):
            try:
                next_obs = env.step(action[i])
            except sim.SimulationError:
                self._reset(i)  # the transition is garbage: drop it and start over
                continue
            qpos, qvel = env.get_state()
            for name, value in (
                ("obs", self.obs[i]),
                ("action", action[i]),
                ("next_obs", next_obs),
                ("next_qpos", qpos),
                ("next_qvel", qvel),
                ("ctrl", env.ctrl),
            ):
                batch[name].append(value)
            self.obs[i] = next_obs
            self.steps[i] += 1
            fell = self.ends_on_fall[i] and env.features().head_height[0] < cfg.fall_head_height
            self.falls += int(fell)
            if fell or self.steps[i] >= cfg.episode_length:
                self._reset(i)
        if batch["obs"]:
            buffer.add(**{name: np.asarray(values, np.float32) for name, values in batch.items()})


def backend_spec(cfg: TrainConfig) -> dict:
    return {
        "id": "dmc_humanoid",
        "actuation": cfg.actuation,
        "pd_scale": cfg.pd_scale,
        "pd_leg_scale": cfg.pd_leg_scale,
    }
