"""Online data collection: a set of simulators stepped together, acting with pi(s, z) for sampled z.

Each env holds its z for `z_resample_steps` steps, explores with smooth (AR(1)) Gaussian noise of the std and
clip the FB target and actor losses use (`actor_std`, `noise_clip`: the data then cover the actions F is asked
about), and restarts from a mix of start states. An episode from `default` or `fall` ends once the head drops
below `fall_head_height`, so falls do not flood the buffer with lying states; one from `random` (the suite's
fallen reset, dropped from 1.5 m) runs its full length: it is the data for getting up.

The simulators live in this process (`workers` 0) or are split over `workers` processes that step their share
in parallel; the policy is always one batched call here, so a GPU run keeps its actor on the GPU.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
from typing import NamedTuple

import numpy as np
import torch

import sim
from training.buffer import ReplayBuffer
from training.config import TrainConfig


class StepResult(NamedTuple):
    """What one env step returns to the collector (None in its place: the simulation became unstable)."""

    next_obs: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    head_height: float


def _step(env, action: np.ndarray) -> StepResult | None:
    try:
        next_obs = env.step(action)
    except sim.SimulationError:
        return None
    qpos, qvel = env.get_state()
    return StepResult(next_obs, qpos, qvel, env.ctrl, float(env.features().head_height[0]))


class LocalEnvs:
    """The envs in this process, stepped one after the other."""

    def __init__(self, spec: dict, n: int, first=None) -> None:
        self.envs = [first or sim.make_backend(spec)] + [sim.make_backend(spec) for _ in range(n - 1)]

    def reset(self, requests: list[tuple[int, int, str]]) -> list[np.ndarray]:
        return [self.envs[i].reset(seed=seed, init=init) for i, seed, init in requests]

    def step(self, actions: np.ndarray) -> list[StepResult | None]:
        return [_step(env, a) for env, a in zip(self.envs, actions, strict=True)]

    def close(self) -> None:
        pass


def _worker(conn, spec: dict, n: int) -> None:
    """A worker process: owns n envs and answers reset and step requests until told to close."""
    # Ctrl-C, and a machine being stopped, signal the whole group: the trainer finishes and then closes us.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)
    envs = LocalEnvs(spec, n)
    while True:
        command, payload = conn.recv()
        if command == "step":
            conn.send(envs.step(payload))
        elif command == "reset":
            conn.send(envs.reset(payload))
        else:
            conn.close()
            return


class ProcessEnvs:
    """The envs split into contiguous shares over worker processes, which step their shares in parallel."""

    def __init__(self, spec: dict, n: int, workers: int) -> None:
        workers = max(1, min(workers, n))
        self.bounds = np.linspace(0, n, workers + 1).round().astype(int)
        context = mp.get_context("spawn")  # no fork of a process that holds torch threads
        self.conns, self.procs = [], []
        for w in range(workers):
            parent, child = context.Pipe()
            proc = context.Process(target=_worker, args=(child, spec, int(self.bounds[w + 1] - self.bounds[w])))
            proc.daemon = True
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)

    def reset(self, requests: list[tuple[int, int, str]]) -> list[np.ndarray]:
        share = np.searchsorted(self.bounds, [i for i, _, _ in requests], side="right") - 1
        for w, conn in enumerate(self.conns):
            mine = [(i - self.bounds[w], s, init) for (i, s, init), k in zip(requests, share, strict=True) if k == w]
            if mine:
                conn.send(("reset", mine))
        answers = {w: iter(conn.recv()) for w, conn in enumerate(self.conns) if w in set(share.tolist())}
        return [next(answers[k]) for k in share]

    def step(self, actions: np.ndarray) -> list[StepResult | None]:
        for w, conn in enumerate(self.conns):
            conn.send(("step", actions[self.bounds[w] : self.bounds[w + 1]]))
        return [result for conn in self.conns for result in conn.recv()]

    def close(self) -> None:
        for conn, proc in zip(self.conns, self.procs, strict=True):
            with contextlib.suppress(BrokenPipeError, OSError):  # a worker that died has nothing to close
                conn.send(("close", None))
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()


class Collector:
    def __init__(self, cfg: TrainConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.env = sim.make_backend(backend_spec(cfg))  # dimensions, spec and features of the envs
        self.pool = (
            ProcessEnvs(backend_spec(cfg), cfg.num_envs, cfg.workers)
            if cfg.workers > 0
            else LocalEnvs(backend_spec(cfg), cfg.num_envs, first=self.env)
        )
        self.obs = np.zeros((cfg.num_envs, self.env.obs_dim), np.float32)
        self.noise = np.zeros((cfg.num_envs, self.env.action_dim), np.float32)
        self.z = torch.zeros(cfg.num_envs, cfg.z_dim)
        self.steps = np.zeros(cfg.num_envs, int)
        self.ends_on_fall = np.zeros(cfg.num_envs, bool)
        self.episodes = 0
        self.falls = 0
        self._reset(list(range(cfg.num_envs)))

    def new_buffer(self, capacity: int, with_z: bool = False) -> ReplayBuffer:
        """An empty buffer with room for what `step` records from these envs (and each row's z, `with_z`)."""
        env = self.env
        dims = {
            "obs": env.obs_dim,
            "next_obs": env.obs_dim,
            "action": env.action_dim,
            "ctrl": env.nu,
            "next_qpos": env.nq,
            "next_qvel": env.nv,
        }
        return ReplayBuffer(capacity, dims | ({"z": self.cfg.z_dim} if with_z else {}))

    def _reset(self, indices: list[int]) -> None:
        if not indices:
            return
        names, weights = zip(*self.cfg.init_mix.items(), strict=True)
        requests = []
        for i in indices:
            init = str(self.rng.choice(names, p=np.asarray(weights) / sum(weights)))
            requests.append((i, int(self.rng.integers(2**31)), init))
            # By the kind of start, not the head's height at reset: a `random` start is dropped from 1.5 m.
            self.ends_on_fall[i] = init != "random"
            self.steps[i] = 0
            self.noise[i] = self.cfg.actor_std * self.rng.standard_normal(self.noise.shape[1])  # stationary
            self.episodes += 1
        for (i, _, _), obs in zip(requests, self.pool.reset(requests), strict=True):
            self.obs[i] = obs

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
        batch = {name: [] for name in buffer.fields}
        restart = []
        for i, result in enumerate(self.pool.step(action)):
            if result is None:
                restart.append(i)  # the transition is garbage: drop it and start over
                continue
            for name, value in (
                ("obs", self.obs[i]),
                ("action", action[i]),
                ("next_obs", result.next_obs),
                ("next_qpos", result.qpos),
                ("next_qvel", result.qvel),
                ("ctrl", result.ctrl),
                ("z", self.z[i].numpy()),
            ):
                if name in batch:
                    batch[name].append(value)
            self.obs[i] = result.next_obs
            self.steps[i] += 1
            fell = self.ends_on_fall[i] and result.head_height < cfg.fall_head_height
            self.falls += int(fell)
            if fell or self.steps[i] >= cfg.episode_length:
                restart.append(i)
        self._reset(restart)
        if batch["obs"]:
            buffer.add(**{name: np.asarray(values, np.float32) for name, values in batch.items()})

    def close(self) -> None:
        self.pool.close()


def backend_spec(cfg: TrainConfig) -> dict:
    return {
        "id": "dmc_humanoid",
        "actuation": cfg.actuation,
        "pd_scale": cfg.pd_scale,
        "pd_leg_scale": cfg.pd_leg_scale,
    }
