"""Every library reward's default can be earned: a held action from some start scores at least half its maximum,
or the reward is listed as needing a skill (a closed-loop behaviour no held action shows), with the reason.

A witness is (backend spec, start, held joint targets); the mean reward over 1.5 s (60 control steps) counts.
"""

import numpy as np
import pytest

import sim
from sim.features import concatenate_features
from sim.poses import get_pose

DEFAULT_BODY = {"id": "dmc_humanoid", "actuation": "pd"}  # pd_scale 0.5, legs 0.1: the shipped model's body
FREE_LEGS = {"id": "dmc_humanoid", "actuation": "pd", "pd_leg_scale": 1.0}  # legs over their whole half range
ARMS_HIGH = {"shoulder1": -1.0, "shoulder2": -0.5, "elbow": 0.5}  # the highest held arm action at pd_scale 0.5

# reward -> (body, start, action (21,) from the backend, or a dict of targets in degrees relative to standing)
WITNESSES = {
    "stand": (DEFAULT_BODY, "default", {}),
    "still": (DEFAULT_BODY, "default", {}),
    "head_height": (DEFAULT_BODY, "default", {}),
    "raise_arms": (DEFAULT_BODY, "default", "arms_high"),
    "hands_height": (DEFAULT_BODY, "default", "arms_high"),
    "lie_down": (DEFAULT_BODY, "lie_back", {}),
    "crouch": (FREE_LEGS, "crouch", "hold_pose"),
    "sit": (FREE_LEGS, "sit", {"right_hip_y": -90, "left_hip_y": -90, "abdomen_y": -20}),
}
NEEDS_A_SKILL = {
    "walk": "1 m/s of the centre of mass, upright: stepping with balance; held or scripted steps fall",
    "run": "10 m/s (the suite's run): far beyond any held action",
    "move": "2 m/s along a direction: locomotion, as walk",
    "spin": "5 rad/s about the vertical, upright: the scripted turn reaches 0.9 rad/s at most",
    "jump": "the head at 1.7 m rising at 1 m/s: a push-off (standing scores about 0.26)",
}


def held_action(env, start: str, how) -> np.ndarray:
    if how == "arms_high":
        action = np.zeros(env.action_dim)
        for side in ("left", "right"):
            for part, value in ARMS_HIGH.items():
                action[env.actuator_names.index(f"{side}_{part}")] = value
        return action
    if how == "hold_pose":
        qpos, _ = get_pose(start)
        return env.targets_to_action(qpos[env.actuator_qpos])
    targets = env.standing_angles.copy()
    for joint, degrees in how.items():
        targets[env.actuator_names.index(joint)] += np.radians(degrees)
    return env.targets_to_action(targets)


def test_every_library_reward_has_a_witness_or_needs_a_skill():
    assert set(WITNESSES) | set(NEEDS_A_SKILL) == set(sim.reward_names())
    assert not set(WITNESSES) & set(NEEDS_A_SKILL)


@pytest.mark.parametrize("name", sorted(WITNESSES))
def test_a_held_action_earns_half_the_default_reward(name):
    body, start, how = WITNESSES[name]
    env = sim.make_backend(body)
    action = held_action(env, start, how)
    env.reset(seed=0, init=start if start == "default" else get_pose(start))
    feats = []
    for _ in range(60):
        env.step(action)
        feats.append(env.features())
    reward = sim.parse_reward({"name": name})
    assert reward(concatenate_features(feats)).mean() >= 0.5 * reward.range[1]


def test_standing_does_not_earn_raised_arms():
    env = sim.make_backend(DEFAULT_BODY)
    env.reset(seed=0, init="default")
    for _ in range(60):
        env.step(np.zeros(env.action_dim))
    assert sim.parse_reward({"name": "raise_arms"})(env.features())[0] < 0.3
