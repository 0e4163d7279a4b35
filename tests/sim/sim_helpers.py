"""Helpers of the sim tests (a plain module: test files import it by name, unlike a conftest)."""

import numpy as np


def random_states(env, n: int, seed: int = 0):
    """Random but plausible states: random roots, joints in range, velocities of a few units."""
    rng = np.random.default_rng(seed)
    m = env.model
    qpos = np.tile(m.qpos0, (n, 1))
    qpos[:, :3] = rng.normal(0, 1, (n, 3)) + np.array([0, 0, 1.0])
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
    qpos[:, 7:] = rng.uniform(lo, hi, (n, m.nq - 7))
    qvel = rng.normal(0, 2, (n, m.nv))
    ctrl = rng.uniform(-1.2, 1.2, (n, m.nu))
    return qpos, qvel, ctrl
