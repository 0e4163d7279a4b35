"""Every method of `AsyncClient` against the real server: the same answers as the sync client."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import numpy as np
import pytest
from bfm_client import AsyncClient, Client, Frame, R, Summary


def run(coroutine):
    return asyncio.run(coroutine)


@pytest.mark.parametrize("wire", ["json", "msgpack"])
def test_every_async_method_answers_as_the_sync_client(server, wire, tmp_path):
    obs = np.random.default_rng(1).standard_normal((4, 67)).astype(np.float32)

    async def session():
        async with AsyncClient(server.url, wire=wire) as client:
            info = await client.model_info()
            assert await client.health() == "ok" and await client.ready() is True
            goal = await client.infer_goal("t_pose")
            reward = await client.infer_reward(reward=R.walk(), num_samples=50, seed=3)
            samples = await client.infer_reward((obs, np.ones(4, np.float32)))
            tracking = await client.infer_tracking(info.clips[0])
            action = await client.act(obs, goal.z)
            q = await client.value(obs[0], action[0], goal.z, reward.z)
            async with client.act_stream(goal.z) as stream:
                streamed = [await stream.send(o) for o in obs]
            items = [item async for item in client.rollout(goal.z, steps=3, seed=0)]
            path = await client.record(tmp_path / f"{wire}.rrd", goal="t_pose", steps=5)
            return info, goal, reward, samples, tracking, action, q, streamed, items, path

    info, goal, reward, samples, tracking, action, q, streamed, items, path = run(session())
    with Client(server.url) as sync:
        assert info == sync.model_info()
        np.testing.assert_array_equal(goal.z, sync.infer_goal("t_pose").z)
        np.testing.assert_array_equal(reward.z, sync.infer_reward(reward="walk", num_samples=50, seed=3).z)
        np.testing.assert_array_equal(samples.z, sync.infer_reward((obs, np.ones(4))).z)
        np.testing.assert_array_equal(tracking.z, sync.infer_tracking(info.clips[0]).z)
        np.testing.assert_array_equal(action, sync.act(obs, goal.z))
        assert q == sync.value(obs[0], action[0], goal.z, reward.z)
        np.testing.assert_array_equal(np.stack(streamed), np.stack([sync.act(o, goal.z) for o in obs]))
        sync_items = list(sync.rollout(goal.z, steps=3, seed=0))
    assert [type(i) for i in items] == [Frame, Frame, Frame, Summary]
    np.testing.assert_array_equal(items[-2].qpos, sync_items[-2].qpos)
    verify = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True, check=False
    )
    assert verify.returncode == 0, verify.stderr
