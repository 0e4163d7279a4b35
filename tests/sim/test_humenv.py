"""The optional HumEnv backend: tested where the public HumEnv is importable, skipped with the reason elsewhere."""

import numpy as np
import pytest

import sim
from sim.humenv_import import humenv_status

AVAILABLE, REASON = humenv_status()
needs_humenv = pytest.mark.skipif(not AVAILABLE, reason=REASON)


def test_registry_names_humenv_and_explains_when_missing():
    assert "humenv" in sim.backend_ids()
    if not AVAILABLE:
        with pytest.raises(ImportError, match="public source"):
            sim.make_backend({"id": "humenv"})


@needs_humenv
def test_humenv_backend_protocol():
    env = sim.make_backend({"id": "humenv"})
    assert isinstance(env, sim.Humanoid)
    assert env.obs_dim == 358 and env.action_dim == 69
    assert env.control_dt == pytest.approx(1 / 30)
    obs = env.reset(seed=0)
    assert obs.shape == (358,) and obs.dtype == np.float32
    for _ in range(5):
        obs = env.step(np.zeros(69))
    assert np.all(np.isfinite(obs))
    qpos, qvel = env.get_state()
    before = env.observation()
    other = env.observation_from_state(qpos + 0.01 * (np.arange(env.nq) >= 7), qvel * 0)
    assert other.shape == (358,)
    np.testing.assert_array_equal(env.observation(), before)
    env.set_state(qpos, qvel)
    np.testing.assert_array_equal(env.get_state()[0], qpos)
