"""`RelabelBuffer` against the model's own reward inference on observations computed by the simulator."""

from __future__ import annotations

import numpy as np
import pytest

import model
import sim
from relabel import RelabelBuffer

SPEC = {"combine": "product", "terms": [{"name": "stand"}, {"name": "raise_arms", "params": {"left": "low"}}]}


@pytest.fixture(scope="module")
def parts(tiny_checkpoint):
    bfm = model.load(tiny_checkpoint)
    backend = sim.make_backend(bfm.metadata["backend"])
    arrays = model.load_inference_buffer(tiny_checkpoint)
    return bfm, backend, arrays, RelabelBuffer.from_arrays(bfm, backend, arrays)


def reference(bfm, backend, arrays, rows, reward, weighted):
    qpos, qvel, ctrl = (arrays[k][rows].astype(np.float64) for k in ("qpos", "qvel", "ctrl"))
    features = sim.extract_features(backend, qpos, qvel, ctrl)
    return bfm.infer_reward(features.observation(), reward(features), weighted=weighted).numpy()


@pytest.mark.parametrize("method", ["plain", "weighted"])
def test_z_equals_the_models_inference_on_the_buffer_observations(parts, method):
    bfm, backend, arrays, buffer = parts
    reward = sim.parse_reward(SPEC)
    z, used = buffer.infer(reward, method)
    assert used == len(arrays["qpos"]) == len(buffer)
    expected = reference(bfm, backend, arrays, slice(None), reward, method == "weighted")
    np.testing.assert_allclose(z, expected, atol=1e-5)


def test_lstsq_equals_the_regression_on_b(parts):
    bfm, backend, arrays, buffer = parts
    reward = sim.parse_reward(SPEC)
    z, _ = buffer.infer(reward, "lstsq", ridge=0.1)
    features = sim.extract_features(
        backend, arrays["qpos"].astype(np.float64), arrays["qvel"].astype(np.float64), arrays["ctrl"].astype(np.float64)
    )
    expected = bfm.infer_reward_lstsq(features.observation(), reward(features).astype(np.float32), ridge=0.1)
    np.testing.assert_allclose(z, expected.numpy(), atol=1e-4)


def test_a_subset_is_reproducible_by_seed_and_a_subset_of_rows(parts):
    bfm, backend, arrays, buffer = parts
    reward = sim.parse_reward({"name": "stand"})
    z, used = buffer.infer(reward, num_samples=50, seed=7)
    assert used == 50 and np.array_equal(z, buffer.infer(reward, num_samples=50, seed=7)[0])
    rows = np.sort(np.random.default_rng(7).choice(len(buffer), 50, replace=False))
    np.testing.assert_allclose(z, reference(bfm, backend, arrays, rows, reward, False), atol=1e-5)
    assert not np.array_equal(z, buffer.infer(reward, num_samples=50, seed=8)[0])
    held_out = RelabelBuffer.from_arrays(bfm, backend, arrays, rows=rows)  # the evaluation keeps some rows apart
    np.testing.assert_allclose(held_out.infer(reward)[0], z, atol=1e-5)


def test_a_reward_with_no_direction_and_a_misshaped_buffer_are_value_errors(parts):
    bfm, backend, arrays, buffer = parts
    with pytest.raises(ValueError, match="zero on every buffer state"):
        buffer.infer(sim.parse_reward({"name": "head_height", "params": {"low": 1000.0, "margin": 0.01}}))
    with pytest.raises(ValueError, match=r"'qvel' must be \(N, 27\), got \[300, 5\]"):
        RelabelBuffer.from_arrays(bfm, backend, {**arrays, "qvel": arrays["qvel"][:, :5]})
