"""Clips (file format, loader, resampling, bad files) and scripted motions."""

import numpy as np
import pytest

import sim
from sim.make_clips import CLIPS, FPS, make_clip_qpos


def test_shipped_clips_load_and_are_valid():
    names = sim.clip_names()
    assert 3 <= len(names) <= 5 and set(names) == set(CLIPS)
    for name in names:
        clip = sim.load_clip(name)
        assert clip.qpos.shape[1] == 28 and clip.qvel.shape == (len(clip), 27)
        assert clip.fps == FPS and 2.0 <= clip.duration <= 6.0
        for t in range(0, len(clip), 15):
            assert sim.validate_pose(clip.qpos[t]) == [], (name, t)


def test_shipped_clips_match_their_script():
    clip = sim.load_clip("squat")
    np.testing.assert_allclose(clip.qpos, make_clip_qpos(*CLIPS["squat"]), atol=1e-6)


def test_resample_to_control_rate(pd_env):
    clip = sim.load_clip("turn_in_place")
    fast = clip.resample(1 / pd_env.control_dt)
    assert fast.fps == 40 and len(fast) == round(clip.duration * 40) + 1
    np.testing.assert_allclose(fast.qpos[0], clip.qpos[0], atol=1e-12)
    np.testing.assert_allclose(fast.qpos[-1], clip.qpos[-1], atol=1e-6)
    # Turning 180 degrees in 3 s: yaw rate pi / 3 about the vertical, up to the smooth ends.
    mid = len(fast) // 2
    assert fast.qvel[mid, 5] == pytest.approx(np.pi / 3, rel=1e-3)
    obs = fast.observations(pd_env)
    assert obs.shape == (len(fast), 67) and obs.dtype == np.float32
    back = fast.resample(FPS)
    np.testing.assert_allclose(back.qpos, clip.qpos, atol=2e-3)


def test_finite_difference_velocity_of_a_linear_motion():
    qpos = np.tile(sim.get_pose("standing")[0], (5, 1))
    qpos[:, 0] = np.arange(5) * 0.1  # 0.1 m per frame at 10 fps: 1 m/s
    clip = sim.clip_from_qpos(qpos, 10)
    np.testing.assert_allclose(clip.qvel[:, 0], 1.0)
    np.testing.assert_allclose(clip.qvel[:, 1:], 0.0, atol=1e-12)


def test_clip_round_trips_through_a_file(tmp_path):
    clip = sim.load_clip("arm_wave")
    clip.save(tmp_path / "wave.npz")
    again = sim.load_clip(tmp_path / "wave.npz")
    np.testing.assert_array_equal(again.qpos, clip.qpos)
    np.testing.assert_array_equal(again.qvel, clip.qvel)


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_bad_clip_files_are_rejected(tmp_path):
    good = sim.load_clip("squat").qpos
    cases = {
        "wrong_nq": ({"qpos": good[:, :20], "fps": 30.0}, "shape \\(T, 28\\)"),
        "nan": ({"qpos": np.where(np.arange(28) == 9, np.nan, good), "fps": 30.0}, "NaN"),
        "zero_fps": ({"qpos": good, "fps": 0.0}, "fps must be"),
        "negative_fps": ({"qpos": good, "fps": -30.0}, "fps must be"),
        "no_fps": ({"qpos": good}, "missing \\['fps'\\]"),
        "bad_qvel": ({"qpos": good, "fps": 30.0, "qvel": np.zeros((3, 27))}, "qvel must have shape"),
        "one_frame": ({"qpos": good[:1], "fps": 30.0}, "at least 2"),
    }
    for name, (arrays, message) in cases.items():
        path = _write(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(ValueError, match=message):
            sim.load_clip(path)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        sim.load_clip(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="shipped clips"):
        sim.load_clip("no_such_clip")
    with pytest.raises(ValueError, match="fps"):
        sim.clip_from_qpos(good, float("nan"))


def test_motion_scripts_play(pd_env):
    names = sim.motion_script_names()
    for required in [
        "stand_sway",
        "raise_left_arm",
        "raise_right_arm",
        "raise_both_arms",
        "squat",
        "lean_forward",
        "reach",
        "kneel",
        "step_in_place",
        "turn",
    ]:
        assert required in names
    out = sim.play_motion_script(pd_env, "squat", seed=0, duration=1.0)
    T = 40
    assert out["obs"].shape == (T + 1, 67) and out["action"].shape == (T, 21)
    assert out["qpos"].shape == (T + 1, 28) and out["qvel"].shape == (T + 1, 27)
    assert np.all(np.abs(out["action"]) <= 1)
    np.testing.assert_allclose(out["obs"], pd_env.observations_from_states(out["qpos"], out["qvel"]), atol=1e-5)
    again = sim.play_motion_script(pd_env, "squat", seed=0, duration=1.0)
    np.testing.assert_array_equal(again["action"], out["action"])
    with pytest.raises(ValueError, match="known scripts"):
        sim.play_motion_script(pd_env, "moonwalk", seed=0)


def test_scripts_move_as_named():
    env = sim.make_backend({"id": "dmc_humanoid", "actuation": "pd", "pd_scale": 1.0, "pd_leg_scale": None})
    arms = sim.play_motion_script(env, "raise_both_arms", seed=0, noise=0.0)
    feats = sim.extract_features(env, arms["qpos"], arms["qvel"])
    assert feats.left_hand_height.max() > 1.6 and feats.head_height.min() > 1.4
    squat = sim.play_motion_script(env, "squat", seed=0, noise=0.0)
    heads = squat["obs"][:, 21]
    assert heads.min() < 1.35 and heads[-1] > 1.4  # goes down and comes back up


def test_scripts_need_pd(torque_env):
    with pytest.raises(ValueError, match="pd"):
        sim.play_motion_script(torque_env, "squat", seed=0)
