"""Concurrent /act calls share forward passes, and each caller still gets exactly its own rows."""

from __future__ import annotations

import asyncio
import threading

import httpx
import numpy as np
import torch
from service_helpers import f32

BATCH_METRICS = ("bfm_act_batch_requests_count", "bfm_act_batch_requests_sum", "bfm_act_batch_rows_sum")


def batch_metrics(server, client) -> dict[str, float]:
    """Forward passes, requests and rows the batcher has counted so far."""
    return {name: server.metric(name, client) for name in BATCH_METRICS}


def test_concurrent_acts_are_batched_and_each_gets_its_own_answer(strict_server, strict_client, bfm, monkeypatch):
    callers = 8
    obs = [f32(i + 1, 67, seed=i) for i in range(callers)]  # different row counts: splits must line up
    zs = [bfm.sample_z(1, torch.Generator().manual_seed(i)).numpy()[0] for i in range(callers)]
    batcher = strict_server.app.state.service.batcher
    queued = threading.Semaphore(0)
    real_act = batcher.act

    async def counted_act(*args):
        answer = asyncio.ensure_future(real_act(*args))
        await asyncio.sleep(0)  # the batcher's act queues the request before its first await
        queued.release()
        return await answer

    monkeypatch.setattr(batcher, "act", counted_act)
    monkeypatch.setattr(batcher, "inline_max_rows", 0)  # a lone call would run on the loop, not the held lane
    before = batch_metrics(strict_server, strict_client)
    # Hold the compute thread: whatever the machine's speed, every call queues before the first pass ends, so
    # the calls share at most two passes (the first batch, already waiting on the thread, and the rest).
    gate = threading.Event()
    batcher.executor.submit(gate.wait, 60)
    answers: list[np.ndarray | None] = [None] * callers

    def call(i: int) -> None:
        with httpx.Client(base_url=strict_server.url, headers=strict_client.headers, timeout=60) as c:
            answer = c.post("/act", json={"obs": obs[i].tolist(), "z": zs[i].tolist()})
            answers[i] = np.asarray(answer.json()["action"], np.float32)

    threads = [threading.Thread(target=call, args=(i,)) for i in range(callers)]
    for t in threads:
        t.start()
    try:
        for _ in range(callers):
            assert queued.acquire(timeout=30), "the calls did not reach the batcher"
    finally:
        gate.set()
    for t in threads:
        t.join(timeout=30)
    for i in range(callers):
        np.testing.assert_allclose(answers[i], bfm.act(obs[i], zs[i]).numpy(), atol=1e-6)
    after = batch_metrics(strict_server, strict_client)
    passes, requests, rows = (after[name] - before[name] for name in BATCH_METRICS)
    assert passes <= 2, f"{callers} queued calls took {passes} forward passes"
    assert requests == callers and rows == sum(len(o) for o in obs), (requests, rows)


def test_batcher_splits_rows_in_process(bfm):
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from service.batching import ActBatcher

    seen: list[tuple[int, int]] = []

    async def main() -> list[np.ndarray]:
        batcher = ActBatcher(
            bfm, ThreadPoolExecutor(1), window_s=0.05, max_rows=1000, on_batch=lambda r, n: seen.append((r, n))
        )
        batcher.start()
        try:
            inputs = [
                (f32(n, 67, n), bfm.sample_z(1 if n % 2 else n, torch.Generator().manual_seed(n)).numpy())
                for n in (1, 2, 3, 4)
            ]
            results = await asyncio.gather(*(batcher.act(o, z, True) for o, z in inputs))
            for (o, z), action in zip(inputs, results, strict=True):
                np.testing.assert_allclose(action, bfm.act(o, z).numpy(), atol=1e-6)
            return results
        finally:
            await batcher.stop()

    asyncio.run(main())
    assert seen == [(4, 10)]


def test_a_lone_closed_loop_client_never_waits_a_window(bfm):
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from service.batching import ActBatcher

    seen: list[tuple[int, int]] = []

    async def main() -> None:
        # A window far longer than the wait below: a request that waited for it would time out.
        batcher = ActBatcher(
            bfm, ThreadPoolExecutor(1), window_s=60.0, max_rows=1000, on_batch=lambda *b: seen.append(b)
        )
        batcher.start()
        try:
            obs, z = f32(1, 67, 0), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()
            for _ in range(5):  # each observation sent the moment the previous action is back
                action = await asyncio.wait_for(batcher.act(obs, z, True), timeout=10.0)
                np.testing.assert_allclose(action, bfm.act(obs, z).numpy(), atol=1e-6)
        finally:
            await batcher.stop()

    asyncio.run(main())
    assert seen == [(1, 1)] * 5


def test_a_lone_small_request_runs_on_the_loop_and_a_large_one_on_the_act_lane(bfm):
    import asyncio
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from service.batching import INLINE_MAX_ROWS, ActBatcher

    async def main() -> None:
        lane = ThreadPoolExecutor(1)
        batcher = ActBatcher(bfm, lane, window_s=0.0, max_rows=1000)
        batcher.start()
        gate = threading.Event()
        lane.submit(gate.wait, 60)  # the act lane is held: only what runs on the loop can answer
        try:
            z = bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()
            small, large = f32(INLINE_MAX_ROWS, 67, 1), f32(INLINE_MAX_ROWS + 1, 67, 2)
            action = await asyncio.wait_for(batcher.act(small, z, True), timeout=10.0)
            np.testing.assert_array_equal(action, bfm.act(small, z).numpy())
            waiting = asyncio.ensure_future(batcher.act(large, z, True))
            await asyncio.sleep(0.2)
            assert not waiting.done()  # queued behind the held lane
            gate.set()
            np.testing.assert_allclose(await asyncio.wait_for(waiting, 10.0), bfm.act(large, z).numpy(), atol=1e-6)
        finally:
            gate.set()
            await batcher.stop()
            lane.shutdown()

    asyncio.run(main())


def test_a_lone_streak_skips_the_loop_turns_until_a_probe_finds_company(bfm):
    from concurrent.futures import ThreadPoolExecutor

    from service.batching import INLINE_YIELDS, LONE_STREAK, PROBE_EVERY, ActBatcher

    passes: list[int] = []
    obs, z = f32(1, 67, 0), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()

    async def main() -> list[int]:
        batcher = ActBatcher(
            bfm, ThreadPoolExecutor(1), 0.01, 1000, on_batch=lambda requests, rows: passes.append(requests)
        )
        batcher.start()
        ticks = 0

        async def ticker() -> None:  # runs once per loop turn a request lets go by
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0)

        ticking = asyncio.create_task(ticker())
        await asyncio.sleep(0)
        try:
            turns = []
            for _ in range(LONE_STREAK + PROBE_EVERY):  # a lone closed loop
                before = ticks
                await batcher.act(obs, z, True)
                turns.append(ticks - before)
            passes.clear()
            for _ in range(PROBE_EVERY + 3):  # then bursts of 3 at once (a probe last in its burst finds none)
                await asyncio.gather(*(batcher.act(obs, z, True) for _ in range(3)))
            return turns
        finally:
            ticking.cancel()
            await batcher.stop()

    turns = asyncio.run(main())
    assert min(turns[:LONE_STREAK]) >= INLINE_YIELDS  # every request of the streak let the loop turn
    assert turns[LONE_STREAK:].count(0) == PROBE_EVERY - 1  # then all but one probe ran at once
    first_shared = next(i for i, requests in enumerate(passes) if requests > 1)
    assert first_shared <= PROBE_EVERY  # a probe found company within PROBE_EVERY requests, then every burst shares
    assert passes[first_shared + 1 :] == [3] * (len(passes) - first_shared - 1) and len(passes) > first_shared + 2
