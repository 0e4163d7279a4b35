"""Checkpoint folders: exact round trips and one clear error for each way a folder can be broken."""

import json
import re

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import model


@pytest.fixture
def saved(tmp_path, bfm):
    return bfm, model.save(bfm, tmp_path / "ckpt")


def test_save_load_round_trip_is_bit_identical(saved):
    original, folder = saved
    loaded = model.load(folder)
    assert loaded.config == original.config and loaded.metadata == original.metadata
    a, b = original.networks.state_dict(), loaded.networks.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not loaded.networks.training and not any(p.requires_grad for p in loaded.networks.parameters())
    obs = np.random.default_rng(0).normal(size=(4, 12))
    z = original.sample_z(1, generator=torch.Generator().manual_seed(0))
    assert torch.equal(loaded.act(obs, z), original.act(obs, z))


def test_extra_training_keys_are_ignored(saved):
    original, folder = saved
    state = load_file(folder / model.checkpoint.WEIGHTS_FILE)
    state["_critic.Fs.0.weight"] = torch.zeros(2, 3)
    state["_target_backward_map.net.0.weight"] = torch.zeros(1)
    save_file(state, folder / model.checkpoint.WEIGHTS_FILE)
    a, b = original.networks.state_dict(), model.load(folder).networks.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_an_unexpected_inference_key_is_named(saved):
    _, folder = saved
    state = load_file(folder / model.checkpoint.WEIGHTS_FILE)
    state["_actor.extra_head.weight"] = torch.zeros(2, 3)  # an actor block the config does not describe
    save_file(state, folder / model.checkpoint.WEIGHTS_FILE)
    with pytest.raises(model.CheckpointError, match=r"keys the config does not describe, e.g. \['_actor.extra_head"):
        model.load(folder)


def test_missing_key_is_named(saved):
    _, folder = saved
    state = load_file(folder / model.checkpoint.WEIGHTS_FILE)
    del state["_actor.embed_s.0.bias" if "_actor.embed_s.0.bias" in state else "_actor.embed_s.0.mlp.1.bias"]
    save_file(state, folder / model.checkpoint.WEIGHTS_FILE)
    with pytest.raises(model.CheckpointError, match=r"missing key ._actor\.embed_s\.0\."):
        model.load(folder)


def test_misshaped_key_is_named(saved):
    _, folder = saved
    state = load_file(folder / model.checkpoint.WEIGHTS_FILE)
    state["_backward_map.net.0.bias"] = torch.zeros(3)
    save_file(state, folder / model.checkpoint.WEIGHTS_FILE)
    with pytest.raises(model.CheckpointError, match=r"'_backward_map.net.0.bias' has shape \(3,\)"):
        model.load(folder)


@pytest.mark.parametrize("name", ["config.json", "model.safetensors"])
def test_missing_file_is_named(saved, name):
    _, folder = saved
    (folder / name).unlink()
    with pytest.raises(model.CheckpointError, match=f"{name}: file is missing"):
        model.load(folder)


def test_truncated_weights_are_reported(saved):
    _, folder = saved
    file = folder / model.checkpoint.WEIGHTS_FILE
    file.write_bytes(file.read_bytes()[:-100])
    with pytest.raises(model.CheckpointError, match=re.escape("model.safetensors: not a readable safetensors file")):
        model.load(folder)


def test_unknown_architecture_is_reported(saved):
    _, folder = saved
    config = json.loads((folder / "config.json").read_text())
    config["archi"]["f"]["model"] = "transformer"
    config["unknown_field"] = 1  # extra fields are fine
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(model.CheckpointError, match=r"archi.f.model: unknown value 'transformer'"):
        model.load(folder)


def test_missing_folder_and_bad_json(tmp_path):
    with pytest.raises(model.CheckpointError, match="not a checkpoint folder"):
        model.load(tmp_path / "nowhere")
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(model.CheckpointError, match=re.escape("config.json: cannot read JSON")):
        model.load(tmp_path)


def test_inference_buffer_round_trip(tmp_path):
    arrays = {
        "qpos": np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32),
        "action": np.ones((5, 2), np.float16),
    }
    assert model.load_inference_buffer(tmp_path) is None
    model.save_inference_buffer(tmp_path, arrays)
    loaded = model.load_inference_buffer(tmp_path)
    assert loaded.keys() == arrays.keys()
    for key, array in arrays.items():
        assert loaded[key].dtype == array.dtype and np.array_equal(loaded[key], array)
