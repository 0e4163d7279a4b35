"""HumEnv's tasks as a reward library: scored by HumEnv's own reward functions, row by row, cached, in parallel.

A task is named as HumEnv names it (`move-ego-0-2`, `jump-2`, `raisearms-l-h`, ...): the 54 of `ALL_TASKS`
are listed, and any name HumEnv's reward classes parse is accepted. A state is scored exactly as Meta
Motivo's `RewardWrapper` does (HumEnv's `RewardFunction.__call__(model, qpos, qvel, ctrl)`: a fresh MjData,
the state and control set, `mj_forward`, `compute`); here one MjData per process is reset with
`mj_resetData` instead of allocated per row, and only the stages of `mj_forward` that the rewards read are
run (`_forward_stages`): the same numbers (tested on every task), about ten times faster than `__call__`.

Scoring many rows fans out over worker processes (spawned once, on first need; the rows sit in shared
memory); a long one logs a progress line. Each task's scores are kept per row (an LRU of tasks), so the
second request for a task, or for a subset of rows already scored, costs no physics.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing
import os
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import shared_memory
from typing import Any

import mujoco
import numpy as np

from sim.humenv_import import make_humenv_env
from sim.rewards import LeafSchema, parse_spec, spec_schema

log = logging.getLogger("sim.humenv")
PARALLEL_MIN_ROWS = 20_000  # fewer rows than this are scored in-process: spawning workers costs seconds
CHUNK_ROWS = 5_000  # rows per job sent to a worker
PROGRESS_EVERY_S = 5.0
MAX_CACHED_TASKS = 64  # task score vectors kept per set of states (8 bytes x rows each)


def _all_tasks() -> list[str]:
    import humenv

    return list(humenv.ALL_TASKS)


def _reward_function(name: str) -> Any:
    """HumEnv's RewardFunction for a task name; ValueError where no reward class parses it."""
    from humenv.env import make_from_name

    return make_from_name(name)


def score_rows(model: mujoco.MjModel, data: mujoco.MjData, function: Any, rows: np.ndarray) -> np.ndarray:
    """HumEnv's reward of each row [qpos | qvel | ctrl], as `function(model, qpos, qvel, ctrl)` computes it."""
    nq, nv = model.nq, model.nv
    forward = _forward_stages(model)
    out = np.empty(len(rows))
    for i, row in enumerate(rows):
        mujoco.mj_resetData(model, data)  # the state of a fresh MjData, without allocating one
        data.qpos[:] = row[:nq]
        data.qvel[:] = row[nq : nq + nv]
        data.ctrl[:] = row[nq + nv :]
        forward(model, data)
        out[i] = function.compute(model, data)
    return out


def _forward_stages(model: mujoco.MjModel) -> Any:
    """What of `mj_forward` HumEnv's rewards read: body poses, centre of mass, position and velocity sensors.

    The same MuJoCo functions `mj_forward` runs for those fields, without collisions, constraints and
    accelerations: the same numbers (tested on every task) in half the time. A model with sensors that need
    accelerations gets the whole `mj_forward`.
    """
    if np.any(model.sensor_needstage > int(mujoco.mjtStage.mjSTAGE_VEL)):
        return mujoco.mj_forward

    def stages(m: mujoco.MjModel, d: mujoco.MjData) -> None:
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_sensorPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_sensorVel(m, d)

    return stages


class HumEnvTask:
    """One HumEnv task as a Reward: scores HumEnvStates (cached per row)."""

    range = (0.0, 1.0)  # every HumEnv reward is a product or convex mix of soft indicators in [0, 1]

    def __init__(self, name: str, function: Any) -> None:
        self.name = name
        self.function = function
        self.spec = {"name": name}

    def __call__(self, states: HumEnvStates) -> np.ndarray:
        return states.score(self.name, self.function)

    def __repr__(self) -> str:
        return f"HumEnvTask({self.name!r})"


class HumEnvRewards:
    """The reward library of the HumEnv backend."""

    def __init__(self, model: mujoco.MjModel, env_kwargs: dict[str, Any], processes: int | None = None) -> None:
        self.model = model
        self.env_kwargs = dict(env_kwargs)  # how workers rebuild the same model
        self.processes = processes or os.cpu_count() or 1
        self._names = _all_tasks()
        self._described: dict[str, dict[str, Any]] | None = None
        self._data: mujoco.MjData | None = None  # scratch for in-process scoring (one thread uses a library)

    def names(self) -> list[str]:
        return list(self._names)

    def describe(self) -> dict[str, dict[str, Any]]:
        if self._described is None:
            self._described = self._describe()
        return self._described

    def _describe(self) -> dict[str, dict[str, Any]]:
        out = {}
        for name in self._names:
            function = _reward_function(name)
            params = {f.name: getattr(function, f.name) for f in dataclasses.fields(function) if f.init and f.repr}
            doc = f"HumEnv {type(function).__name__}; parameters are given in the task name"
            out[name] = {"params": params, "doc": doc, "range": list(HumEnvTask.range)}
        return out

    def parse(self, spec: dict[str, Any]) -> HumEnvTask:
        return parse_spec(spec, self._leaf)

    def spec_schema(
        self, max_depth: int, ref: Callable[[str], str]
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """The grammar over the listed tasks (other names HumEnv parses are accepted too, but not enumerated)."""
        return spec_schema(max_depth, ref, {name: LeafSchema(None, nonnegative=True) for name in self._names})

    def _leaf(self, spec: dict[str, Any], where: str) -> HumEnvTask:
        extra = sorted(set(spec) - {"name", "params"})
        if extra:
            raise ValueError(f"{where}: unknown keys {extra}; a reward is {{'name'}} or {{'combine', 'terms'}}")
        name = spec.get("name")
        if spec.get("params"):
            raise ValueError(
                f"{where}: HumEnv tasks take their parameters in the name (e.g. 'move-ego-45-3'), not 'params'"
            )
        function = None
        if isinstance(name, str):
            with contextlib.suppress(ValueError):  # no reward class parses it: refused just below
                function = _reward_function(name)
        if function is None or type(function).__name__ == "ZeroReward":
            raise ValueError(
                f"{where}: unknown HumEnv task {name!r}; HumEnv's tasks: {self._names} "
                "(or any name its reward classes parse, e.g. 'move-ego-45-3', 'crawl-0.4-1-u')"
            )
        return HumEnvTask(name, function)

    def scratch(self) -> mujoco.MjData:
        if self._data is None:
            self._data = mujoco.MjData(self.model)
        return self._data

    def states(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray | None = None) -> HumEnvStates:
        """N states with the control applied (the action: HumEnv's ctrl is the action; None: zeros)."""
        m = self.model
        # float32 buffers stay float32 (half the memory of 500k rows; widening to float64 per row is exact)
        given = [np.asarray(a) for a in (qpos, qvel) + (() if ctrl is None else (ctrl,))]
        dtype = np.float32 if all(a.dtype == np.float32 for a in given) else np.float64
        qpos, qvel = np.atleast_2d(np.asarray(qpos, dtype)), np.atleast_2d(np.asarray(qvel, dtype))
        ctrl = np.zeros((len(qpos), m.nu), dtype) if ctrl is None else np.atleast_2d(np.asarray(ctrl, dtype))
        for name, array, width in (("qpos", qpos, m.nq), ("qvel", qvel, m.nv), ("ctrl", ctrl, m.nu)):
            if array.ndim != 2 or array.shape != (len(qpos), width):
                raise ValueError(f"{name} must have shape ({len(qpos)}, {width}), got {array.shape}")
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{name} contains NaN or inf")
        store = _Store(self, np.concatenate([qpos, qvel, ctrl], axis=1))
        return HumEnvStates(store, np.arange(len(qpos)))


class HumEnvStates:
    """Rows of one set of states (a view: `states[rows]` shares the scores cached so far)."""

    def __init__(self, store: _Store, rows: np.ndarray) -> None:
        self._store = store
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, rows: np.ndarray) -> HumEnvStates:
        return HumEnvStates(self._store, self.rows[rows])

    def score(self, name: str, function: Any) -> np.ndarray:
        return self._store.score(name, function, self.rows)


class _Store:
    """The rows [qpos | qvel | ctrl] of a set of states, their cached scores, and the workers scoring them."""

    def __init__(self, library: HumEnvRewards, rows: np.ndarray) -> None:
        self.library = library
        self.rows = rows
        self._scores: OrderedDict[str, np.ndarray] = OrderedDict()
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def score(self, name: str, function: Any, rows: np.ndarray) -> np.ndarray:
        with self._lock:
            scores = self._scores.pop(name, None)
            if scores is None:
                scores = np.full(len(self.rows), np.nan)
            missing = rows[np.isnan(scores[rows])]
            if len(missing):
                missing = np.unique(missing)
                scores[missing] = self._compute(name, function, missing)
            self._scores[name] = scores  # most recently used last
            while len(self._scores) > MAX_CACHED_TASKS:
                self._scores.popitem(last=False)
            return scores[rows]

    def _compute(self, name: str, function: Any, rows: np.ndarray) -> np.ndarray:
        if len(rows) < PARALLEL_MIN_ROWS or self.library.processes < 2:
            return score_rows(self.library.model, self.library.scratch(), function, self.rows[rows])
        return self._parallel(name, rows)

    def _parallel(self, name: str, rows: np.ndarray) -> np.ndarray:
        pool = self._workers()
        started = last = time.perf_counter()
        chunks = [rows[i : i + CHUNK_ROWS] for i in range(0, len(rows), CHUNK_ROWS)]
        futures = [pool.submit(_worker_score, name, chunk) for chunk in chunks]
        out, done = [], 0
        for chunk, future in zip(chunks, futures, strict=True):
            out.append(future.result())
            done += len(chunk)
            now = time.perf_counter()
            if now - last >= PROGRESS_EVERY_S and done < len(rows):
                last = now
                log.info(
                    "relabelling %s: %d/%d states (%.0f%%), %.0f states/s",
                    name,
                    done,
                    len(rows),
                    100 * done / len(rows),
                    done / (now - started),
                )
        elapsed = time.perf_counter() - started
        if elapsed >= PROGRESS_EVERY_S:
            log.info(
                "relabelled %s: %d states in %.1f s (%.0f states/s)", name, len(rows), elapsed, len(rows) / elapsed
            )
        return np.concatenate(out)

    def _workers(self) -> ProcessPoolExecutor:
        if self._pool is None:
            memory = shared_memory.SharedMemory(create=True, size=self.rows.nbytes)
            shared = np.ndarray(self.rows.shape, self.rows.dtype, buffer=memory.buf)
            shared[:] = self.rows
            self._pool = ProcessPoolExecutor(
                max_workers=self.library.processes,
                mp_context=multiprocessing.get_context("spawn"),  # never fork a process holding torch threads
                initializer=_worker_init,
                initargs=(self.library.env_kwargs, memory.name, self.rows.shape, self.rows.dtype.str),
            )
            weakref.finalize(self, _release, self._pool, memory)
        return self._pool


def _release(pool: ProcessPoolExecutor, memory: shared_memory.SharedMemory) -> None:
    pool.shutdown(wait=False, cancel_futures=True)
    memory.close()
    memory.unlink()


# ---- in the worker processes ----------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _worker_init(env_kwargs: dict[str, Any], memory_name: str, shape: tuple[int, int], dtype: str) -> None:
    model = make_humenv_env(env_kwargs).model
    memory = shared_memory.SharedMemory(name=memory_name)  # the parent's resource tracker already knows it
    _WORKER.update(
        model=model,
        data=mujoco.MjData(model),
        memory=memory,  # kept open for the worker's lifetime
        rows=np.ndarray(shape, np.dtype(dtype), buffer=memory.buf),
        functions={},
    )


def _worker_score(name: str, rows: np.ndarray) -> np.ndarray:
    functions = _WORKER["functions"]
    if name not in functions:
        functions[name] = _reward_function(name)
    return score_rows(_WORKER["model"], _WORKER["data"], functions[name], _WORKER["rows"][rows])
