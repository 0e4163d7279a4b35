"""The /act micro-batcher: concurrent requests that arrive within a short window share one forward pass.

One consumer task per `mean` flag (the stochastic policy draws noise for the whole batch, so the two kinds
cannot share a pass). A batch closes when its window ends or it holds `max_rows` rows; while it runs on the
act lane the next one is already filling, so under load batches grow by themselves.

The window is only waited for when there is concurrency to gain from: a request that arrives while others
are outstanding (queued or in the running pass), or a batch whose queue already holds more. A lone client
pays no window, even a closed loop that sends its next observation the moment it has its action (a rule on
the time since the previous arrival would make such a client wait a window on every step); under
concurrent load every batch gets one.

A lone small request, with nothing else outstanding, does not even go to the act lane: it runs on the event
loop (`INLINE_MAX_ROWS`), after letting the requests already on the sockets reach the batcher (any that do make
it a batch again). Bulk work never runs on the loop, so it still cannot delay control. Those loop turns only buy
something under concurrency: once `LONE_STREAK` requests in a row found no company, only one in `PROBE_EVERY`
pays them, and the first that finds company turns them back on for every request.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from model import BFM
from service.deps import to_numpy

# A lone request of at most this many rows runs on the event loop itself, with the act lane idle: a forward
# pass of ~0.15 ms costs less there than the hand-off to the lane's thread and back (~0.1 ms, several times
# that on a busy machine). Larger ones still go to the lane, so the loop never stalls on a big batch.
INLINE_MAX_ROWS = 8
# Loop turns a lone request waits before it runs inline: one for the event loop to poll the sockets, one for
# the requests read there to reach the batcher. Any that did make it a batch.
INLINE_YIELDS = 2
# A lone closed loop (the common control client) then skips those turns (~0.02-0.04 ms a request) on all but one
# request in PROBE_EVERY; under load a probe finds company within PROBE_EVERY requests and batching resumes.
LONE_STREAK = 64
PROBE_EVERY = 16


@dataclass
class _Pending:
    obs: np.ndarray  # n x obs_dim
    z: np.ndarray  # 1 x z_dim or n x z_dim
    future: asyncio.Future | None  # None: run inline, nobody waits on it
    concurrent: bool = False  # others were outstanding when it arrived: worth a window


class ActBatcher:
    def __init__(
        self,
        model: BFM,
        executor: Executor,
        window_s: float,
        max_rows: int,
        on_batch: Callable[[int, int], None] = lambda requests, rows: None,
        inline_max_rows: int = INLINE_MAX_ROWS,
    ) -> None:
        self.model = model
        self.executor = executor
        self.window_s = window_s
        self.max_rows = max_rows
        self.on_batch = on_batch
        self.inline_max_rows = inline_max_rows
        self._queues: dict[bool, asyncio.Queue[_Pending]] = {}
        self._consumers: list[asyncio.Task] = []
        self._outstanding = 0  # requests queued or in a pass, both kinds
        self._lone_streak = 0  # inline-sized requests in a row that found no company

    def start(self) -> None:
        for mean in (True, False):
            self._queues[mean] = asyncio.Queue()
            self._consumers.append(asyncio.create_task(self._consume(mean), name=f"act-batcher-{mean}"))

    async def stop(self) -> None:
        for task in self._consumers:
            task.cancel()
        await asyncio.gather(*self._consumers, return_exceptions=True)
        self._consumers.clear()

    async def act(self, obs: np.ndarray, z: np.ndarray, mean: bool) -> np.ndarray:
        """Actions (n x action_dim) for obs (n x obs_dim) with z (1 or n rows), checked by the caller."""
        others = self._outstanding
        self._outstanding += 1
        if others:
            self._lone_streak = 0
        try:
            if others == 0 and len(obs) <= self.inline_max_rows and await self._still_alone():
                actions = self._forward([_Pending(obs, z, None)], mean)
                self.on_batch(1, len(obs))
                return actions
            future = asyncio.get_running_loop().create_future()
            self._queues[mean].put_nowait(_Pending(obs, z, future, self._outstanding > 1))
            return await future
        finally:
            self._outstanding -= 1

    async def _still_alone(self) -> bool:
        """After the requests already read from the sockets had their turn: is this one still the only one?
        (Without asking, on a lone streak's requests between probes.)"""
        self._lone_streak += 1
        if self._lone_streak > LONE_STREAK and self._lone_streak % PROBE_EVERY:
            return True
        for _ in range(INLINE_YIELDS):
            await asyncio.sleep(0)
        return self._outstanding == 1  # any that came meanwhile found this one outstanding: streak reset

    async def _collect(self, queue: asyncio.Queue[_Pending]) -> list[_Pending]:
        loop = asyncio.get_running_loop()
        batch = [await queue.get()]
        rows = len(batch[0].obs)
        window = self.window_s if (batch[0].concurrent or not queue.empty()) else 0.0
        deadline = loop.time() + window
        while rows < self.max_rows:
            if queue.empty():
                remaining = deadline - loop.time()
                if remaining <= 0:
                    break
                try:
                    batch.append(await asyncio.wait_for(queue.get(), remaining))
                except TimeoutError:
                    break
            else:
                batch.append(queue.get_nowait())
            rows += len(batch[-1].obs)
        return [p for p in batch if not p.future.done()]  # a caller that went away needs no answer

    async def _consume(self, mean: bool) -> None:
        queue = self._queues[mean]
        loop = asyncio.get_running_loop()
        while True:
            batch = await self._collect(queue)
            if not batch:
                continue
            try:
                actions = await loop.run_in_executor(self.executor, self._forward, batch, mean)
            except Exception as error:  # noqa: BLE001 (inputs were checked: a bug; tell every caller)
                for pending in batch:
                    if not pending.future.done():
                        pending.future.set_exception(error)
                continue
            start = 0
            for pending in batch:
                n = len(pending.obs)
                if not pending.future.done():
                    pending.future.set_result(actions[start : start + n])
                start += n
            self.on_batch(len(batch), start)

    def _forward(self, batch: list[_Pending], mean: bool) -> np.ndarray:
        return forward_rows(self.model, [(p.obs, p.z) for p in batch], mean)


def forward_rows(model: BFM, inputs: list[tuple[np.ndarray, np.ndarray]], mean: bool) -> np.ndarray:
    """One forward pass for the (obs, z) of several requests, checked by the routes (z one row or one per obs
    row): their actions, rows in order. The model does not check them again (`BFM.act_unchecked`)."""
    if len(inputs) == 1:
        obs, z = inputs[0]
    else:
        obs = np.concatenate([obs for obs, _ in inputs])
        z = np.concatenate([np.broadcast_to(z, (len(obs_i), z.shape[1])) for obs_i, z in inputs])
    return to_numpy(model.act_unchecked(obs, z, mean=mean))


class Batcher(Protocol):
    """What the /act route needs of a batcher: `ActBatcher`, or Ray Serve's (service/engines/ray_serve.py)."""

    def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def act(self, obs: np.ndarray, z: np.ndarray, mean: bool) -> np.ndarray: ...
