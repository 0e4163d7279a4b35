"""`python -m training.inference_buffer`: a buffer from a checkpoint's own policy, written where the server finds it."""

import shutil

import numpy as np
import pytest

import model
import sim
from training.inference_buffer import main


def test_the_command_writes_a_buffer_of_policy_states_from_both_inits(humenv_checkpoint, tmp_path, capsys):
    folder = tmp_path / "public"
    shutil.copytree(humenv_checkpoint, folder)
    (folder / model.checkpoint.BUFFER_FILE).unlink()
    assert main([str(folder), "--states", "25", "--episode-length", "10", "--seed", "3"]) == 0
    assert str(folder / model.checkpoint.BUFFER_FILE) in capsys.readouterr().out
    rows = model.load_inference_buffer(folder)
    assert {k: v.shape for k, v in rows.items()} == {
        "qpos": (25, 76),
        "qvel": (25, 75),
        "action": (25, 69),
        "observation": (25, 358),
    }
    env = sim.make_backend({"id": "humenv"})
    # each row's observation is HumEnv's at that row's state, and the actions are the policy's, in [-1, 1]
    np.testing.assert_allclose(
        env.observation_from_state(rows["qpos"][12].astype(np.float64), rows["qvel"][12].astype(np.float64)),
        rows["observation"][12],
        atol=1e-4,
    )
    assert np.all(np.abs(rows["action"]) <= 1)
    # episode 1 starts from HumEnv's T-pose (upright, still), episode 2 from a fall (a random orientation)
    first = env.reset(seed=3, init="default")
    assert np.abs(rows["observation"][0] - first).max() < np.abs(rows["observation"][10] - first).max()


def test_a_checkpoint_that_does_not_fit_its_backend_is_one_line(tiny_checkpoint, tmp_path, capsys):
    if not sim.humenv_status()[0]:
        pytest.skip(sim.humenv_status()[1])
    folder = tmp_path / "public_suite_sized"  # no metadata: HumEnv, whose obs (358) is not the model's (67)
    shutil.copytree(tiny_checkpoint, folder)
    (folder / model.checkpoint.METADATA_FILE).unlink()
    assert main([str(folder), "--states", "5"]) == 1
    assert "does not fit backend" in capsys.readouterr().err
