"""Outputs of our model on checkpoints written by the public reference implementation, matched to 1e-5."""

from pathlib import Path

import numpy as np
import pytest

import model

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures"
LAYOUTS = ["metamotivo-layout-simple", "metamotivo-layout-residual"]

pytestmark = pytest.mark.skipif(not FIXTURES.is_dir(), reason=f"reference fixtures not found at {FIXTURES}")


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_function_matches_reference(layout):
    bfm = model.load(FIXTURES / layout)
    ref = np.load(FIXTURES / layout / "reference.npz")
    outputs = {
        "act_mean": bfm.act(ref["obs"], ref["z"], mean=True),
        "backward": bfm.backward(ref["obs"]),
        "forward": bfm.forward(ref["obs"], ref["z"], ref["action_in"]),
        "goal_z": bfm.infer_goal(ref["obs"][:1]),
        "reward_z": bfm.infer_reward(ref["next_obs"], ref["reward"])[None],
        "reward_wr_z": bfm.infer_reward(ref["next_obs"], ref["reward"], weighted=True)[None],
        "tracking_z": bfm.infer_tracking(ref["traj"]),
    }
    for name, value in outputs.items():
        np.testing.assert_allclose(value.numpy(), ref[name], atol=1e-5, rtol=0, err_msg=name)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_reference_layout_sizes_and_ignored_training_keys(layout):
    bfm = model.load(FIXTURES / layout)
    assert (bfm.obs_dim, bfm.action_dim, bfm.z_dim, bfm.seq_length) == (358, 69, 32, 8)
    assert bfm.config.archi.f.model == layout.rsplit("-", 1)[1]
    assert bfm.metadata == {}
