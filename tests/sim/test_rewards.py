"""Library rewards: ranges, determinism, compositions' formulas, spec errors, feature storage."""

import json

import numpy as np
import pytest
from sim_helpers import random_states

import sim

# One non-default parameter set per reward, so every branch is evaluated.
VARIANTS = {
    "move": [{}, {"speed": 0}, {"speed": 1.5, "angle": 90}],
    "raise_arms": [{}, {"left": "low", "right": "mid"}],
    "lie_down": [{}, {"face": "down"}, {"face": "any"}],
    "spin": [{}, {"speed": -3}, {"speed": 0}],
    "head_height": [{}, {"low": 0.5, "high": 1.0, "margin": 0.2}],
    "hands_height": [{}, {"low": 1.0, "high": 1.3}],
}


@pytest.fixture(scope="module")
def feats(torque_env):
    qpos, qvel, ctrl = random_states(torque_env, 300, seed=11)
    qpos[:50] = torque_env.standing_qpos
    qvel[:50] *= 0.1
    return sim.extract_features(torque_env, qpos, qvel, ctrl)


def test_registry_describes_every_reward():
    described = sim.describe_rewards()
    names = sim.reward_names()
    assert set(described) == set(names)
    for required in [
        "stand",
        "walk",
        "run",
        "move",
        "raise_arms",
        "crouch",
        "sit",
        "lie_down",
        "spin",
        "jump",
        "head_height",
        "hands_height",
        "still",
    ]:
        assert required in names
    json.dumps(described)
    for entry in described.values():
        assert entry["doc"] and entry["range"] == [0.0, 1.0]


@pytest.mark.parametrize("name", sim.reward_names())
def test_library_rewards_in_range_finite_deterministic(name, feats):
    for params in VARIANTS.get(name, [{}]):
        reward = sim.parse_reward({"name": name, "params": params})
        r = reward(feats)
        assert r.shape == (len(feats),) and r.dtype == np.float64
        assert np.all(np.isfinite(r))
        lo, hi = reward.range
        assert np.all((r >= lo) & (r <= hi)), (name, params, r.min(), r.max())
        np.testing.assert_array_equal(r, reward(feats))
        assert reward.spec == sim.parse_reward(json.loads(json.dumps(reward.spec))).spec


def test_rewards_react_to_their_features(torque_env):
    stand = torque_env.standing_qpos
    f = sim.extract_features(torque_env, stand[None], np.zeros((1, 27)))
    assert sim.parse_reward({"name": "stand"})(f)[0] > 0.9
    assert sim.parse_reward({"name": "still"})(f)[0] == 1.0
    assert sim.parse_reward({"name": "lie_down"})(f)[0] < 0.1
    spin = np.zeros((1, 27))
    spin[0, 5] = 6.0  # yaw rate of an upright torso
    assert sim.parse_reward({"name": "spin"})(sim.extract_features(torque_env, stand[None], spin))[0] > 0.9
    assert (
        sim.parse_reward({"name": "spin", "params": {"speed": -5}})(
            sim.extract_features(torque_env, stand[None], spin)
        )[0]
        == 0.0
    )


def _terms(feats):
    a = sim.parse_reward({"name": "stand"})(feats)
    b = sim.parse_reward({"name": "raise_arms", "params": {"left": "low", "right": "mid"}})(feats)
    return a, b


def test_compositions_follow_their_formulas(feats):
    a, b = _terms(feats)
    terms = [
        {"weight": 0.3, "name": "stand"},
        {"weight": 0.7, "name": "raise_arms", "params": {"left": "low", "right": "mid"}},
    ]

    def get(combine):
        return sim.parse_reward({"combine": combine, "terms": terms})(feats)

    np.testing.assert_allclose(get("sum"), 0.3 * a + 0.7 * b)
    np.testing.assert_allclose(get("product"), a**0.3 * b**0.7)
    geometric = [{**term, "weight": 3 * term["weight"]} for term in terms]  # sum 3: neither 1 nor the count of terms
    np.testing.assert_allclose(
        sim.parse_reward({"combine": "geometric", "terms": geometric})(feats), (a**0.9 * b**2.1) ** (1 / 3.0)
    )
    np.testing.assert_allclose(get("min"), np.minimum(0.3 * a, 0.7 * b))
    np.testing.assert_allclose(get("max"), np.maximum(0.3 * a, 0.7 * b))
    unweighted = [{"name": "stand"}, {"name": "raise_arms", "params": {"left": "low", "right": "mid"}}]
    np.testing.assert_allclose(sim.parse_reward({"combine": "min", "terms": unweighted})(feats), np.minimum(a, b))
    np.testing.assert_allclose(sim.parse_reward({"combine": "product", "terms": unweighted})(feats), a * b)


def test_product_with_a_zero_term_is_zero(feats, torque_env):
    stand = torque_env.standing_qpos
    f = sim.extract_features(torque_env, stand[None], np.zeros((1, 27)))
    spec = {"combine": "product", "terms": [{"name": "stand"}, {"name": "lie_down"}, {"name": "spin"}]}
    assert sim.parse_reward({"name": "spin"})(f)[0] == 0.0
    assert sim.parse_reward(spec)(f)[0] == 0.0


def test_nested_composition_and_range(feats):
    spec = {
        "combine": "sum",
        "terms": [
            {"weight": 0.5, "name": "still"},
            {"weight": 0.5, "combine": "geometric", "terms": [{"name": "stand"}, {"weight": 2, "name": "jump"}]},
        ],
    }
    reward = sim.parse_reward(spec)
    r = reward(feats)
    assert reward.range == (0.0, 1.0)
    assert np.all((r >= 0) & (r <= 1))
    still = sim.parse_reward({"name": "still"})(feats)
    stand = sim.parse_reward({"name": "stand"})(feats)
    jump = sim.parse_reward({"name": "jump"})(feats)
    np.testing.assert_allclose(r, 0.5 * still + 0.5 * (stand * jump**2) ** (1 / 3))


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"name": "fly"}, "allowed: \\['crouch'"),
        ({"name": "move", "params": {"sped": 1}}, "allowed params.*speed"),
        ({"name": "move", "params": {"speed": "fast"}}, "finite number"),
        ({"name": "move", "params": {"speed": -1}}, ">= 0"),
        ({"name": "raise_arms", "params": {"left": "up"}}, "one of \\['low', 'mid', 'high'\\]"),
        ({"name": "head_height", "params": {"low": 1.0, "high": 0.5}}, "high must be >= low"),
        (
            {"combine": "average", "terms": [{"name": "stand"}]},
            "allowed: \\['sum', 'product', 'min', 'max', 'geometric'\\]",
        ),
        ({"combine": "sum", "terms": []}, "non-empty"),
        ({"combine": "product", "terms": [{"weight": 0, "name": "stand"}]}, "weights > 0"),
        ({"combine": "sum", "terms": [{"weight": float("nan"), "name": "stand"}]}, "finite"),
        ({"combine": "sum", "terms": [{"name": "stand"}], "extra": 1}, "unknown keys"),
        ({"name": "stand", "weight": 2}, "unknown keys"),
        ("stand", "must be a dict"),
    ],
)
def test_bad_specs_are_clear_errors(spec, message):
    with pytest.raises(ValueError, match=message):
        sim.parse_reward(spec)


def test_features_store_and_restore(feats):
    arrays = sim.features_to_arrays(feats)
    restored = sim.features_from_arrays({k: v.copy() for k, v in arrays.items()})
    r = sim.parse_reward({"name": "walk"})
    np.testing.assert_array_equal(r(restored), r(feats))
    np.testing.assert_array_equal(restored.observation(), feats.observation())
    with pytest.raises(ValueError, match="missing"):
        sim.features_from_arrays({k: v for k, v in arrays.items() if k != "ctrl"})


def test_env_features_match_extracted(pd_env):
    pd_env.reset(seed=2, init="fall")
    for _ in range(3):
        pd_env.step(np.full(21, 0.5))
    live = pd_env.features()
    qpos, qvel = pd_env.get_state()
    batch = sim.extract_features(pd_env, qpos[None], qvel[None], pd_env.ctrl[None])
    for key, value in sim.features_to_arrays(live).items():
        np.testing.assert_allclose(value, sim.features_to_arrays(batch)[key], atol=1e-12, err_msg=key)


def _nested(depth: int) -> dict:
    spec: dict = {"name": "stand"}
    for _ in range(depth):
        spec = {"combine": "max", "terms": [spec, {"name": "walk", "weight": 0.5}]}
    return spec


GRAMMAR_CASES = [  # (spec, valid): the parser and the JSON Schema grammar must agree on each
    ("walk", True),
    ({"name": "move", "params": {"speed": 1, "angle": -90}}, True),
    ({"name": "head_height", "params": {"high": None, "margin": 0.1}}, True),
    ({"combine": "product", "terms": [{"name": "stand"}, {"weight": 0.5, "name": "raise_arms"}]}, True),
    ({"combine": "sum", "terms": [{"weight": -2, "name": "walk"}, {"weight": 1000, "name": "run"}]}, True),
    ({"combine": "geometric", "terms": [{"combine": "sum", "terms": [{"name": "walk", "weight": 2}]}]}, True),
    (_nested(4), True),
    (  # its range overflows a float: an infinite bound, not an OverflowError
        {
            "combine": "product",
            "terms": [{"weight": 999, "combine": "sum", "terms": [{"name": "walk", "weight": 999}]}],
        },
        True,
    ),
    ({"combine": "product", "terms": [{"combine": "sum", "terms": [{"name": "walk", "weight": -1}]}]}, False),
    ({"combine": "min", "terms": [{"name": "walk", "weight": 0}]}, False),
    ({"combine": "sum", "terms": [{"name": "walk", "weight": 1001}]}, False),
    ({"combine": "mean", "terms": [{"name": "walk"}]}, False),
    ({"combine": "sum", "terms": []}, False),
    ({"name": "move", "params": {"speed": -1}}, False),
    ({"name": "spin", "params": {"speed": -1}}, True),
    ({"name": "raise_arms", "params": {"left": "up"}}, False),
    ({"name": "stand", "params": {"speed": 1}}, False),
    ({"name": "stand", "params": 0}, False),
    ({"name": "stand", "weight": 2}, False),
    ({"name": "fly"}, False),
]


@pytest.mark.parametrize(("spec", "valid"), GRAMMAR_CASES)
def test_the_json_schema_grammar_agrees_with_the_parser(spec, valid):
    import jsonschema

    from sim import rewards

    root, defs = rewards.spec_schema(4, lambda name: f"#/$defs/{name}")
    validator = jsonschema.Draft202012Validator({**root, "$defs": defs})
    assert validator.is_valid(spec) == valid
    if valid:
        rewards.parse_reward({"name": spec} if isinstance(spec, str) else spec)
    else:
        with pytest.raises(ValueError):
            rewards.parse_reward({"name": spec} if isinstance(spec, str) else spec)


def test_the_grammar_stops_at_its_depth():
    import jsonschema

    from sim import rewards

    root, defs = rewards.spec_schema(4, lambda name: f"#/$defs/{name}")
    validator = jsonschema.Draft202012Validator({**root, "$defs": defs})
    assert validator.is_valid(_nested(4)) and not validator.is_valid(_nested(5))
