"""Data collection: which episodes end early on a fall, and what reaches the buffer."""

import numpy as np
import torch

from training.buffer import ReplayBuffer
from training.collect import Collector
from training.config import TrainConfig


def collect(init: str, steps: int) -> tuple[Collector, ReplayBuffer]:
    cfg = TrainConfig(num_envs=2, episode_length=steps + 1, init_mix={init: 1.0})
    collector = Collector(cfg, np.random.default_rng(0))
    buffer = collector.new_buffer(10_000)
    for _ in range(steps):
        collector.step(None, lambda n: torch.zeros(n, cfg.z_dim), buffer)
    return collector, buffer


def test_fallen_reset_episodes_run_their_full_length_on_the_floor():
    # The suite's reset drops the body from 1.5 m: its head starts high, and the episode must not end at landing.
    collector, buffer = collect("random", steps=60)
    assert collector.episodes == 2 and collector.falls == 0
    head = np.array(
        [
            collector.env.extract_features(q[None].astype(np.float64), v[None].astype(np.float64)).head_height[0]
            for q, v in zip(buffer.arrays["next_qpos"][-10:], buffer.arrays["next_qvel"][-10:], strict=True)
        ]
    )
    assert (head < 0.8).all()


def test_a_start_that_topples_ends_at_the_fall():
    collector, _ = collect("fall", steps=120)  # tilted 15-45 degrees with random actions: down within 3 s
    assert collector.falls >= 2 and collector.episodes > 2


def test_exploration_noise_is_the_noise_the_fb_targets_query():
    # The FB target and the actor loss ask F about pi(s') + N(0, actor_std) clipped at noise_clip: collect that.
    cfg = TrainConfig(num_envs=2, episode_length=400, init_mix={"default": 1.0}, actor_std=0.2, noise_clip=0.3)
    collector = Collector(cfg, np.random.default_rng(0))
    buffer = collector.new_buffer(10_000)

    def zero_policy(obs, z):
        return np.zeros((len(obs), collector.env.action_dim), np.float32)

    for _ in range(100):
        collector.step(zero_policy, lambda n: torch.zeros(n, cfg.z_dim), buffer)
    action = buffer.arrays["action"][: buffer.size]
    assert np.abs(action).max() <= 0.3 + 1e-6
    clipped_std = 0.2 * 0.88  # the std of N(0, 0.2^2) clipped at 1.5 sigma
    assert abs(action.std() - clipped_std) < 0.03


def test_worker_processes_collect_exactly_what_one_process_does():
    def run(workers: int) -> dict[str, np.ndarray]:
        cfg = TrainConfig(num_envs=3, workers=workers, episode_length=15, init_mix={"default": 0.5, "random": 0.5})
        collector = Collector(cfg, np.random.default_rng(3))
        buffer = collector.new_buffer(1_000)

        def policy(obs, z):  # state-dependent, deterministic
            return np.tanh(obs[:, :21] * 0.1).astype(np.float32)

        for t in range(40):
            collector.step(None if t < 5 else policy, lambda n: torch.zeros(n, cfg.z_dim), buffer)
        collector.close()
        return {k: v[: buffer.size] for k, v in buffer.arrays.items()} | {"episodes": np.array(collector.episodes)}

    local, parallel = run(0), run(2)
    assert int(local["episodes"]) > 3  # episodes ended and restarted along the way
    for name, values in local.items():
        np.testing.assert_array_equal(parallel[name], values, err_msg=name)
