"""Times relabelling N buffer states with a composed reward: sim's vectorised path vs the suite's reward per state.

    python -m bench.relabel [--n 50000]

The vectorised path evaluates a composition over features extracted once (as the service does at start-up);
the baseline sets each state in a dm_control suite physics and calls the suite task's `get_reward` (the
`stand` task alone, which is less work than the composition). Feature extraction is timed and reported apart.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sim

COMPOSED = {"combine": "sum", "terms": [
    {"weight": 0.5, "name": "stand"},
    {"weight": 0.5, "combine": "product", "terms": [
        {"name": "raise_arms", "params": {"left": "high", "right": "low"}},
        {"name": "move", "params": {"speed": 1.0, "angle": 90}},
    ]},
]}


def buffer_states(env, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    m = env.model
    qpos = np.tile(env.standing_qpos, (n, 1))
    qpos[:, :3] += rng.normal(0, 0.2, (n, 3))
    quat = np.tile([1.0, 0, 0, 0], (n, 1)) + rng.normal(0, 0.3, (n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(m.jnt_range[1:, 0], m.jnt_range[1:, 1], (n, m.nq - 7))
    return qpos, rng.normal(0, 1, (n, m.nv)), rng.uniform(-1, 1, (n, m.nu))


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50_000, help="number of buffer states")
    args = parser.parse_args()

    env = sim.make_backend({"id": "dmc_humanoid", "actuation": "torque"})
    qpos, qvel, ctrl = buffer_states(env, args.n)
    start = time.perf_counter()
    feats = sim.extract_features(env, qpos, qvel, ctrl)
    t_extract = time.perf_counter() - start
    reward = sim.parse_reward(COMPOSED)
    t_vec = best_of(lambda: reward(feats), repeats=5)

    from dm_control import suite

    suite_env = suite.load("humanoid", "stand", task_kwargs={"random": 0})
    physics, task = suite_env.physics, suite_env.task

    def per_state():
        out = np.empty(args.n)
        for i in range(args.n):
            with physics.reset_context():
                physics.data.qpos[:] = qpos[i]
                physics.data.qvel[:] = qvel[i]
            physics.data.ctrl[:] = ctrl[i]
            out[i] = task.get_reward(physics)
        return out

    start = time.perf_counter()
    suite_rewards = per_state()
    t_suite = time.perf_counter() - start
    stand = sim.parse_reward({"name": "stand"})(feats)
    assert np.max(np.abs(stand - suite_rewards)) < 1e-6, "vectorised stand differs from the suite's"

    print(f"states:                              {args.n}")
    print(f"feature extraction (once):           {t_extract * 1e3:9.1f} ms")
    print(f"vectorised composed reward:          {t_vec * 1e3:9.1f} ms")
    print(f"suite stand reward, per state:       {t_suite * 1e3:9.1f} ms")
    print(f"ratio (suite per state / vectorised): {t_suite / t_vec:8.0f}x")
    print(f"ratio incl. feature extraction:       {t_suite / (t_vec + t_extract):8.1f}x")


if __name__ == "__main__":
    main()
