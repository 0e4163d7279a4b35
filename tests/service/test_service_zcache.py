"""The z cache of rewards relabelled on the buffer: a hit answers the very bytes of a fresh computation."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from bfm_client import codec
from service_helpers import post_msgpack

from service.zcache import ZCache

HITS, MISSES = ('{result="hit"}', '{result="miss"}')
COUNTER = "bfm_z_cache_lookups_total"


def z_bytes(client, body: dict) -> bytes:
    answer = post_msgpack(client, "/infer/reward", body)
    assert answer.status_code == 200, answer.text
    z = codec.unpackb(answer.content)["z"]
    assert z.dtype == np.float32
    return z.tobytes()


def counts(server, client) -> tuple[float, float]:
    return server.metric(COUNTER, client, HITS), server.metric(COUNTER, client, MISSES)


def test_a_repeated_reward_is_a_hit_with_the_same_bits_whatever_its_spelling(server, client):
    spec = {"name": "move", "params": {"speed": 1.25}}
    hits, misses = counts(server, client)
    first = z_bytes(client, {"reward": spec})
    assert counts(server, client) == (hits, misses + 1)
    # The canonical spec: defaults filled in, numbers as floats, key order and the method's default spelling.
    for same in (
        {"reward": spec},
        {"reward": {"params": {"angle": 0, "speed": 1.25}, "name": "move"}},
        {"reward": spec, "method": "plain", "seed": 5},  # no subset: the seed selects nothing
        {"reward": spec, "num_samples": 10**6},  # more than the buffer holds: every state
    ):
        assert z_bytes(client, same) == first, same
    assert counts(server, client) == (hits + 4, misses + 1)


def test_every_argument_that_changes_z_is_part_of_the_key(server, client):
    spec = {"name": "move", "params": {"speed": 1.5}}
    variants = [
        {"reward": spec},
        {"reward": spec, "weighted": True},
        {"reward": spec, "method": "lstsq"},
        {"reward": spec, "method": "lstsq", "ridge": 0.5},
        {"reward": spec, "num_samples": 100},
        {"reward": spec, "num_samples": 100, "seed": 1},
        {"reward": {"name": "move", "params": {"speed": 1.75}}},
    ]
    hits, misses = counts(server, client)
    answers = [z_bytes(client, body) for body in variants]
    assert counts(server, client) == (hits, misses + len(variants))
    assert len(set(answers)) == len(variants)  # seven keys, seven different z
    assert [z_bytes(client, body) for body in variants] == answers  # and each one again, from the cache
    assert counts(server, client) == (hits + len(variants), misses + len(variants))


def test_an_evicted_answer_is_recomputed_bit_for_bit(strict_server, strict_client):
    # strict_server keeps two entries: A, B, C evicts A, so A is computed afresh and must match its first bits.
    specs = [{"reward": {"name": "spin", "params": {"speed": s}}} for s in (1.0, 2.0, 3.0)]
    first = [z_bytes(strict_client, body) for body in specs]
    hits, misses = counts(strict_server, strict_client)
    assert z_bytes(strict_client, specs[0]) == first[0]
    assert counts(strict_server, strict_client) == (hits, misses + 1)  # a miss: it had been evicted
    assert z_bytes(strict_client, specs[2]) == first[2]  # the most recent two are still there
    assert counts(strict_server, strict_client) == (hits + 1, misses + 1)


def test_a_refused_reward_is_not_cached(server, client):
    never = {"reward": {"name": "head_height", "params": {"low": 1000.0, "margin": 0.01}}}  # no head is 1 km high
    hits, misses = counts(server, client)
    for _ in range(2):
        answer = client.post("/infer/reward", json=never)
        assert answer.status_code == 422 and "zero on every buffer state" in answer.json()["detail"]
    assert counts(server, client) == (hits, misses + 2)


def test_the_cache_is_a_bounded_lru():
    seen: list[bool] = []
    cache = ZCache(2, seen.append)
    computed: list[str] = []

    def get(key: str) -> str:
        async def compute() -> str:
            computed.append(key)
            return key.upper()

        return asyncio.run(cache.get_or_compute(key, compute))

    assert [get(k) for k in "abab"] == ["A", "B", "A", "B"]
    assert computed == ["a", "b"] and seen == [False, False, True, True]
    get("a")  # a is now the most recent, so c evicts b
    get("c")
    assert len(cache) == 2
    get("a")
    get("b")
    assert computed == ["a", "b", "c", "b"]


def test_a_cache_of_size_zero_computes_every_time():
    computed = []
    cache = ZCache(0)

    async def compute() -> int:
        computed.append(1)
        return 1

    for _ in range(3):
        asyncio.run(cache.get_or_compute("k", compute))
    assert len(computed) == 3 and len(cache) == 0


def test_a_cached_z_cannot_be_changed_by_its_reader(server):
    from service import tasks
    from service.schemas import RewardInference

    state = server.app.state.service
    inferred = asyncio.run(tasks.reward_from_spec(state, {"name": "stand"}, RewardInference()))
    with pytest.raises(ValueError, match="read-only"):
        inferred.z[0] = 1.0
