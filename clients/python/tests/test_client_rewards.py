"""The reward builder: the specs it writes equal the hand-written JSON, and the server accepts them."""

from __future__ import annotations

import numpy as np
import pytest
from bfm_client import Client, Frame, R, Reward
from bfm_client.rewards import PARAMS, as_spec

CASES = [
    (R.walk(), {"name": "walk"}),
    (R.move(speed=2), {"name": "move", "params": {"speed": 2}}),
    (R.move(2, 90), {"name": "move", "params": {"speed": 2, "angle": 90}}),
    (
        R.move(speed=2) * R.raise_arms("high", "high"),
        {
            "combine": "product",
            "terms": [
                {"name": "move", "params": {"speed": 2}},
                {"name": "raise_arms", "params": {"left": "high", "right": "high"}},
            ],
        },
    ),
    (0.5 * R.stand() + R.walk(), {"combine": "sum", "terms": [{"weight": 0.5, "name": "stand"}, {"name": "walk"}]}),
    (
        R.stand() + R.walk() + R.run(),
        {"combine": "sum", "terms": [{"name": "stand"}, {"name": "walk"}, {"name": "run"}]},
    ),
    (
        R.stand() * R.still() * R.crouch(head_height=1.0),
        {
            "combine": "product",
            "terms": [{"name": "stand"}, {"name": "still"}, {"name": "crouch", "params": {"head_height": 1.0}}],
        },
    ),
    (
        R.stand() - 0.25 * R.spin(speed=-3),
        {"combine": "sum", "terms": [{"name": "stand"}, {"weight": -0.25, "name": "spin", "params": {"speed": -3}}]},
    ),
    (
        R.min(R.sit(), 2 * R.lie_down("any")),
        {"combine": "min", "terms": [{"name": "sit"}, {"weight": 2.0, "name": "lie_down", "params": {"face": "any"}}]},
    ),
    (
        R.max(R.jump(), R.head_height(low=1.0, high=1.4)),
        {"combine": "max", "terms": [{"name": "jump"}, {"name": "head_height", "params": {"low": 1.0, "high": 1.4}}]},
    ),
    (
        R.geometric(3 * R.hands_height(), R.stand()),
        {"combine": "geometric", "terms": [{"weight": 3.0, "name": "hands_height"}, {"name": "stand"}]},
    ),
    (2 * R.walk(), {"combine": "sum", "terms": [{"weight": 2.0, "name": "walk"}]}),
    (
        (R.stand() + R.walk()) * R.still(),
        {
            "combine": "product",
            "terms": [{"combine": "sum", "terms": [{"name": "stand"}, {"name": "walk"}]}, {"name": "still"}],
        },
    ),
    (R.term("move", speed=np.float32(1.5)), {"name": "move", "params": {"speed": 1.5}}),
]


@pytest.mark.parametrize("reward, spec", CASES, ids=[str(i) for i in range(len(CASES))])
def test_the_builder_writes_the_hand_written_spec(reward, spec):
    assert reward.spec() == spec
    assert as_spec(reward) == spec


def test_the_server_accepts_every_spec_and_scores_it_as_the_json(server):
    # A rollout's `score` parses any spec without inferring z (some specs are zero on the tiny random buffer).
    with Client(server.url) as client:
        z = client.infer_goal("t_pose").z
        for reward, spec in CASES:
            built = [f.reward for f in client.rollout(z, score=reward, steps=2, seed=0) if isinstance(f, Frame)]
            hand = [f.reward for f in client.rollout(z, score=spec, steps=2, seed=0) if isinstance(f, Frame)]
            assert built == hand and len(built) == 2 and all(np.isfinite(built))
        composed = R.move(speed=1) * R.raise_arms("high", "mid") + 0.1 * R.stand()
        np.testing.assert_array_equal(
            client.infer_reward(reward=composed).z, client.infer_reward(reward=composed.spec()).z
        )


def test_the_table_mirrors_the_servers_rewards_and_parameter_order(server):
    with Client(server.url) as client:
        info = client.model_info()
    assert sorted(PARAMS) == sorted(info.rewards)
    for name, details in info.reward_details.items():
        assert PARAMS[name] == tuple(details["params"]), name


def test_misuse_is_a_clear_local_error():
    with pytest.raises(AttributeError, match="unknown reward 'wlak'"):
        R.wlak()
    with pytest.raises(TypeError, match="at most 2 positional"):
        R.move(1, 2, 3)
    with pytest.raises(TypeError, match="given twice"):
        R.move(1, speed=2)
    with pytest.raises(TypeError, match="weight is a number"):
        R.walk() * "x"
    with pytest.raises(TypeError):
        R.min()
    assert isinstance(R.walk(), Reward) and R.walk() == R.walk() and "walk" in repr(R.walk())
