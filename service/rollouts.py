"""Server-side rollouts: a bounded pool of simulator threads, frames handed to the event loop, cancellation.

Each worker thread owns its own backend (a MuJoCo MjData is not thread-safe), created on its first rollout.
The pool never queues: when every worker is busy a new rollout is refused at once (503 + Retry-After), so
a request can never wait behind an unbounded backlog. A rollout stops at the next step once its `cancelled`
event is set, which the router does when the client goes away.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

import sim
from model import BFM
from service.deps import to_numpy
from service.errors import ServiceError
from service.metrics import Metrics
from service.recording import Trajectory


@dataclass
class RolloutPlan:
    """A rollout with its task already turned into z: everything the worker needs, checked."""

    z: torch.Tensor  # 1 x z_dim for every step, or steps x z_dim
    steps: int
    init: Any  # one of the backend's init names, or (qpos, qvel)
    seed: int | None
    mean: bool
    score: sim.Reward | None  # reported per frame where present
    task: dict = field(default_factory=dict)  # what was asked, for the recording's task document


class PoolFull(ServiceError):
    def __init__(self, retry_after_s: int) -> None:
        super().__init__(503, "all rollout workers are busy; retry later", headers={"Retry-After": str(retry_after_s)})


class FrameChannel:
    """Frames from a worker thread to the event loop, bounded: a slow reader slows the rollout, never memory."""

    def __init__(self, loop: asyncio.AbstractEventLoop, capacity: int = 256) -> None:
        self._loop = loop
        self._queue: asyncio.Queue[Any] = asyncio.Queue()
        self._slots = threading.Semaphore(capacity)
        self.cancelled = threading.Event()

    def put(self, item: Any) -> bool:
        """From the worker: hand over `item`; False once the reader is gone (stop the rollout)."""
        while not self._slots.acquire(timeout=0.1):
            if self.cancelled.is_set():
                return False
        if self.cancelled.is_set():
            return False
        self._loop.call_soon_threadsafe(self._queue.put_nowait, item)
        return True

    def close(self, item: Any) -> None:
        """From the worker: the last item, delivered whatever the capacity."""
        self._loop.call_soon_threadsafe(self._queue.put_nowait, item)

    async def get_many(self) -> list[Any]:
        """Everything available, waiting for the first item (a client gone cancels the wait)."""
        items = [await self._queue.get()]
        while not self._queue.empty():
            items.append(self._queue.get_nowait())
        for _ in items:
            self._slots.release()
        return items


FrameSink = Callable[[int, np.ndarray, np.ndarray, float | None], bool]  # (step, qpos, action, reward) -> go on


def simulate(model: BFM, backend: Any, plan: RolloutPlan, sink: FrameSink, cancelled: threading.Event) -> dict:
    """Run `plan` on `backend`, handing each step to `sink`; returns the summary."""
    started = time.perf_counter()
    generator = None if plan.mean else torch.Generator(device=model.device).manual_seed(plan.seed or 0)
    status, detail, total, steps = "done", None, 0.0, 0
    try:
        obs = backend.reset(seed=plan.seed, init=plan.init)
        per_step = plan.z.shape[0] > 1
        for t in range(plan.steps):
            if cancelled.is_set():
                status = "cancelled"
                break
            action = to_numpy(
                model.act(obs, plan.z[t : t + 1] if per_step else plan.z, mean=plan.mean, generator=generator)[0]
            )
            obs = backend.step(action)
            steps += 1
            reward = None if plan.score is None else float(plan.score(backend.reward_states())[0])
            total += reward or 0.0
            if not sink(t, backend.get_state()[0], action, reward):
                status = "cancelled"
                break
    except sim.SimulationError as error:
        status, detail = "unstable", str(error)
    except ValueError as error:  # e.g. an initial state the backend refuses
        status, detail = "error", str(error)
    wall = time.perf_counter() - started
    summary = {
        "type": "summary",
        "steps": steps,
        "return": total if plan.score is not None else None,
        "wall_time_s": wall,
        "steps_per_s": steps / wall if wall > 0 else 0.0,
        "status": status,
    }
    return summary if detail is None else {**summary, "detail": detail}


class RolloutPool:
    def __init__(self, size: int, backend_spec: dict, metrics: Metrics, retry_after_s: int = 1) -> None:
        self.size = size
        self.backend_spec = backend_spec
        self.metrics = metrics
        self.retry_after_s = retry_after_s
        self._executor = ThreadPoolExecutor(max_workers=size, thread_name_prefix="bfm-rollout")
        self._local = threading.local()
        self._lock = threading.Lock()
        self._in_flight = 0
        self._active: set[threading.Event] = set()  # cancel events of running rollouts, for close()

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def _backend(self) -> Any:
        if getattr(self._local, "backend", None) is None:
            self._local.backend = sim.make_backend(self.backend_spec)
        return self._local.backend

    def submit(self, job: Callable[[Any], Any], cancelled: threading.Event) -> Future:
        """Run `job(backend)` on a free worker, or raise PoolFull at once; `cancelled` is the job's stop flag."""
        with self._lock:
            if self._in_flight >= self.size:
                raise PoolFull(self.retry_after_s)
            self._in_flight += 1
            self._active.add(cancelled)
        self.metrics.rollouts_in_flight.inc()
        try:
            return self._executor.submit(self._run, job, cancelled)
        except RuntimeError:  # shutting down
            self._release(cancelled)
            raise ServiceError(
                503, "the server is shutting down", headers={"Retry-After": str(self.retry_after_s)}
            ) from None

    def _run(self, job: Callable[[Any], Any], cancelled: threading.Event) -> Any:
        try:
            return job(self._backend())
        finally:
            self._release(cancelled)

    def _release(self, cancelled: threading.Event) -> None:
        with self._lock:
            self._in_flight -= 1
            self._active.discard(cancelled)
        self.metrics.rollouts_in_flight.dec()

    def close(self) -> None:
        """Stop every running rollout (a worker may be waiting on a reader that will never read) and join."""
        with self._lock:
            for cancelled in self._active:
                cancelled.set()
        self._executor.shutdown(wait=True, cancel_futures=True)


class TrajectoryRecorder:
    """A FrameSink that keeps the frames in arrays for a recording."""

    def __init__(self, steps: int, nq: int, action_dim: int, scored: bool) -> None:
        self.qpos = np.empty((steps, nq))
        self.action = np.empty((steps, action_dim), dtype=np.float32)
        self.reward = np.empty(steps) if scored else None
        self.count = 0

    def __call__(self, step: int, qpos: np.ndarray, action: np.ndarray, reward: float | None) -> bool:
        self.qpos[step], self.action[step] = qpos, action
        if self.reward is not None:
            self.reward[step] = reward
        self.count = step + 1
        return True

    def trajectory(self, task: dict, summary: dict) -> Trajectory:
        n = self.count
        return Trajectory(
            self.qpos[:n], self.action[:n], None if self.reward is None else self.reward[:n], task, summary
        )
