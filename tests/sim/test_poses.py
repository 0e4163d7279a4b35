"""Named goal poses are valid static states and give observations."""

import mujoco
import numpy as np
import pytest

import sim
from sim.placement import lowest_point
from sim.poses import GROUND_TOLERANCE, MAX_PENETRATION
from sim.suite_model import kinematic_model


def test_at_least_ten_poses():
    names = sim.pose_names()
    assert len(names) >= 10
    for required in [
        "standing",
        "t_pose",
        "arms_up",
        "crouch",
        "sit",
        "lie_back",
        "lie_front",
        "kneel",
        "one_leg",
        "lean_forward",
    ]:
        assert required in names


@pytest.mark.parametrize("name", sim.pose_names())
def test_pose_is_valid(name):
    qpos, qvel = sim.get_pose(name)
    assert qpos.shape == (28,) and np.all(qvel == 0)
    assert sim.validate_pose(qpos) == []
    # The checks themselves, spelled out.
    m = kinematic_model()
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    assert all(-c.dist <= MAX_PENETRATION for c in d.contact[: d.ncon])
    assert abs(lowest_point(m, d)) <= GROUND_TOLERANCE
    joints = qpos[7:]
    assert np.all((joints >= m.jnt_range[1:, 0]) & (joints <= m.jnt_range[1:, 1]))
    assert np.isclose(np.linalg.norm(qpos[3:7]), 1)


@pytest.mark.parametrize("name", sim.pose_names())
def test_pose_observation(name, pd_env):
    qpos, qvel = sim.get_pose(name)
    obs = pd_env.observation_from_state(qpos, qvel)
    assert obs.shape == (67,) and np.all(np.isfinite(obs)) and np.all(obs[-27:] == 0)


def test_poses_score_on_their_rewards(torque_env):
    def score(pose, spec):
        qpos, qvel = sim.get_pose(pose)
        return sim.parse_reward(spec)(sim.extract_features(torque_env, qpos[None], qvel[None]))[0]

    assert score("standing", {"name": "stand"}) > 0.95
    assert score("arms_up", {"name": "raise_arms"}) > 0.95
    assert score("crouch", {"name": "crouch"}) > 0.9
    assert score("sit", {"name": "sit"}) > 0.9
    assert score("lie_back", {"name": "lie_down", "params": {"face": "up"}}) > 0.95
    assert score("lie_front", {"name": "lie_down", "params": {"face": "down"}}) > 0.95
    assert score("lie_back", {"name": "lie_down", "params": {"face": "down"}}) < 0.05


def test_unknown_pose_and_invalid_states():
    with pytest.raises(KeyError, match=r"known poses.*standing"):
        sim.get_pose("handstand")
    qpos, _ = sim.get_pose("standing")
    sunk = qpos.copy()
    sunk[2] -= 0.1
    assert any("penetrate" in p for p in sim.validate_pose(sunk))
    floating = qpos.copy()
    floating[2] += 0.5
    assert any("floor" in p for p in sim.validate_pose(floating))
    bent = qpos.copy()
    bent[7 + 6] = 3.0  # a knee far outside its range
    assert any("outside" in p for p in sim.validate_pose(bent))
