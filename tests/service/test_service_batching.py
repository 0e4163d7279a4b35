"""Concurrent /act calls share forward passes, and each caller still gets exactly its own rows."""

from __future__ import annotations

import threading

import httpx
import numpy as np
import torch
from service_helpers import f32


def test_concurrent_acts_are_batched_and_each_gets_its_own_answer(strict_server, strict_client, bfm):
    callers = 8
    obs = [f32(i + 1, 67, seed=i) for i in range(callers)]  # different row counts: splits must line up
    zs = [bfm.sample_z(1, torch.Generator().manual_seed(i)).numpy()[0] for i in range(callers)]
    batches_before = strict_server.metric("bfm_act_batch_requests_count", strict_client)
    answers: list[np.ndarray | None] = [None] * callers
    barrier = threading.Barrier(callers)

    def call(i: int) -> None:
        with httpx.Client(base_url=strict_server.url, headers=strict_client.headers, timeout=30) as c:
            barrier.wait()
            answer = c.post("/act", json={"obs": obs[i].tolist(), "z": zs[i].tolist()})
            answers[i] = np.asarray(answer.json()["action"], np.float32)

    threads = [threading.Thread(target=call, args=(i,)) for i in range(callers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    for i in range(callers):
        np.testing.assert_allclose(answers[i], bfm.act(obs[i], zs[i]).numpy(), atol=1e-6)
    batches = strict_server.metric("bfm_act_batch_requests_count", strict_client) - batches_before
    requests = strict_server.metric("bfm_act_batch_requests_sum", strict_client)
    assert batches < callers, f"{callers} concurrent calls took {batches} forward passes"
    assert requests >= callers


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
