"""The backend's observation and the stand/walk/run rewards equal dm_control.suite's for the same state."""

import numpy as np
import pytest
from dm_control import suite
from sim_helpers import random_states

import sim


def _suite_obs(physics, task, qpos, qvel):
    with physics.reset_context():
        physics.data.qpos[:] = qpos
        physics.data.qvel[:] = qvel
    obs = task.get_observation(physics)
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()])


def test_observation_order_matches_suite_keys(suite_env):
    keys = list(suite_env.task.get_observation(suite_env.physics).keys())
    assert keys == ["joint_angles", "head_height", "extremities", "torso_vertical", "com_velocity", "velocity"]


@pytest.mark.parametrize("actuation", ["torque", "pd"])
def test_observation_equals_suite_on_random_states(suite_env, actuation, torque_env, pd_env):
    env = torque_env if actuation == "torque" else pd_env
    qpos, qvel, _ = random_states(env, 25, seed=1)
    batch = env.observations_from_states(qpos, qvel)
    assert batch.shape == (25, 67) and batch.dtype == np.float32
    for i in range(len(qpos)):
        want = _suite_obs(suite_env.physics, suite_env.task, qpos[i], qvel[i])
        np.testing.assert_allclose(batch[i], want, rtol=1e-6, atol=1e-5)
        np.testing.assert_array_equal(env.observation_from_state(qpos[i], qvel[i]), batch[i])
        env.set_state(qpos[i], qvel[i])
        np.testing.assert_allclose(env.observation(), want, rtol=1e-6, atol=1e-5)


def test_stepped_observation_equals_suite_after_the_same_controls(suite_env, torque_env):
    env = suite.load("humanoid", "walk", task_kwargs={"random": 3})
    time_step = env.reset()
    qpos, qvel = env.physics.data.qpos.copy(), env.physics.data.qvel.copy()
    torque_env.reset(init=(qpos, qvel))
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, 21)
        time_step = env.step(action)
        ours = torque_env.step(action)
        want = np.concatenate([np.ravel(v) for v in time_step.observation.values()])
        np.testing.assert_allclose(ours, want, rtol=1e-5, atol=1e-4)
        reward = sim.parse_reward({"name": "walk"})(torque_env.features())[0]
        assert abs(reward - time_step.reward) < 1e-6


@pytest.mark.parametrize("task", ["stand", "walk", "run"])
def test_suite_rewards_equal_get_reward(task, torque_env):
    env = suite.load("humanoid", task, task_kwargs={"random": 0})
    physics, suite_task = env.physics, env.task
    qpos, qvel, ctrl = random_states(torque_env, 60, seed=2)
    # Make a share of the states score high: standing heads, small controls and slow COMs.
    qpos[:20] = np.tile(torque_env.standing_qpos, (20, 1))
    qvel[:20] *= 0.2
    ctrl[:20] *= 0.3
    feats = sim.extract_features(torque_env, qpos, qvel, ctrl)
    ours = sim.parse_reward({"name": task})(feats)
    want = []
    for i in range(len(qpos)):
        with physics.reset_context():
            physics.data.qpos[:] = qpos[i]
            physics.data.qvel[:] = qvel[i]
        physics.data.ctrl[:] = ctrl[i]
        want.append(suite_task.get_reward(physics))
    np.testing.assert_allclose(ours, want, rtol=0, atol=1e-6)
    assert max(want) > 0.3  # the check covers the non-trivial part of the reward
