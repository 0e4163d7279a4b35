"""Every endpoint over real HTTP, JSON and msgpack, and every number checked against the model in-process."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from bfm_client import codec
from service_helpers import f32, post_msgpack
from websockets.sync.client import connect

import sim
from sim import motions

OBS, ACTION, Z = 67, 21, 16


def as_f32(value) -> np.ndarray:
    return np.asarray(value, dtype=np.float32)


def test_health_and_readiness(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready"}


def test_model_info(client, tiny_checkpoint, bfm):
    info = client.get("/model").json()
    assert (info["obs_dim"], info["action_dim"], info["z_dim"], info["seq_length"]) == (OBS, ACTION, Z, 8)
    assert info["backend"] == sim.make_backend(bfm.metadata["backend"]).spec()
    assert info["backend"]["id"] == "dmc_humanoid" and info["backend"]["pd_scale"] == 0.15
    assert info["control_dt"] == pytest.approx(0.025)
    assert info["checkpoint"]["name"] == tiny_checkpoint.name and len(info["checkpoint"]["sha256"]) == 64
    assert info["inference_buffer_size"] == 300
    assert set(info["rewards"]) == set(sim.reward_names()) and "walk" in info["reward_details"]
    assert info["poses"] == sim.pose_names() and info["clips"] == motions.clip_names()
    packed = codec.unpackb(client.get("/model", headers={"accept": codec.MSGPACK}).content)
    assert packed["z_dim"] == Z


@pytest.mark.parametrize("method", ["plain", "weighted", "lstsq"])
def test_reward_from_samples_equals_model(client, bfm, method):
    next_obs, reward = f32(50, OBS, 1), np.random.default_rng(2).random(50).astype(np.float32)
    body = {"samples": {"next_obs": next_obs.tolist(), "reward": reward.tolist()}, "method": method}
    answer = client.post("/infer/reward", json=body)
    assert answer.status_code == 200, answer.text
    if method == "lstsq":
        expected = bfm.infer_reward_lstsq(next_obs, reward)
    else:
        expected = bfm.infer_reward(next_obs, reward, weighted=method == "weighted")
    np.testing.assert_array_equal(as_f32(answer.json()["z"]), expected.numpy())
    assert answer.json()["num_samples"] == 50 and answer.json()["method"] == method
    packed = post_msgpack(
        client, "/infer/reward", {"samples": {"next_obs": next_obs, "reward": reward}, "method": method}
    )
    z = codec.unpackb(packed.content)["z"]
    assert z.dtype == np.float32
    np.testing.assert_array_equal(z, expected.numpy())


def _buffer_reference(tiny_checkpoint, bfm, spec, rows=None, weighted=False):
    import model

    buffer = model.load_inference_buffer(tiny_checkpoint)
    backend = sim.make_backend(bfm.metadata["backend"])
    qpos, qvel, ctrl = (buffer[k].astype(np.float64) for k in ("qpos", "qvel", "ctrl"))
    if rows is not None:
        qpos, qvel, ctrl = qpos[rows], qvel[rows], ctrl[rows]
    features = backend.extract_features(qpos, qvel, ctrl)
    reward = sim.parse_reward(spec)(features).astype(np.float32)
    return bfm.infer_reward(features.observation(), reward, weighted=weighted).numpy()


@pytest.mark.parametrize("weighted", [False, True])
def test_reward_by_name_relabels_the_cached_buffer(client, bfm, tiny_checkpoint, weighted):
    spec = {"combine": "sum", "terms": [{"name": "walk"}, {"name": "raise_arms", "weight": 0.5}]}
    answer = client.post("/infer/reward", json={"reward": spec, "weighted": weighted})
    assert answer.status_code == 200, answer.text
    assert answer.json()["source"] == "buffer" and answer.json()["num_samples"] == 300
    expected = _buffer_reference(tiny_checkpoint, bfm, spec, weighted=weighted)
    np.testing.assert_allclose(as_f32(answer.json()["z"]), expected, rtol=1e-5, atol=1e-5)
    by_name = client.post("/infer/reward", json={"reward": "stand"}).json()["z"]
    np.testing.assert_allclose(as_f32(by_name), _buffer_reference(tiny_checkpoint, bfm, {"name": "stand"}), atol=1e-5)


def test_reward_subset_is_reproducible_by_seed(client, bfm, tiny_checkpoint):
    # The property, not the sampler: a seed names one subset of the buffer, another seed another one.
    z = {}
    for seed in (3, 3, 4):
        answer = client.post("/infer/reward", json={"reward": "stand", "num_samples": 100, "seed": seed}).json()
        assert answer["num_samples"] == 100 and answer["source"] == "buffer"
        z.setdefault(seed, []).append(as_f32(answer["z"]))
    np.testing.assert_array_equal(z[3][0], z[3][1])
    whole = _buffer_reference(tiny_checkpoint, bfm, {"name": "stand"})
    for subset in (z[3][0], z[4][0]):  # both differ from the whole buffer's z, and from each other
        assert np.abs(subset - whole).max() > 1e-3
    assert np.abs(z[3][0] - z[4][0]).max() > 1e-3
    everything = client.post("/infer/reward", json={"reward": "stand", "num_samples": 300, "seed": 4}).json()
    np.testing.assert_allclose(as_f32(everything["z"]), whole, atol=1e-5)  # no subset: the seed changes nothing


def test_goal_from_pose_qpos_and_obs(client, bfm):
    backend = sim.make_backend(bfm.metadata["backend"])
    qpos, qvel = sim.get_pose("t_pose")
    expected = bfm.infer_goal(backend.observation_from_state(qpos, qvel)).numpy()[0]
    np.testing.assert_array_equal(as_f32(client.post("/infer/goal", json={"pose": "t_pose"}).json()["z"]), expected)
    from_qpos = client.post("/infer/goal", json={"qpos": qpos.tolist()}).json()["z"]
    np.testing.assert_allclose(as_f32(from_qpos), expected, atol=1e-5)  # qpos travels as float32
    obs = f32(3, OBS, 4)
    batch = post_msgpack(client, "/infer/goal", {"obs": obs})
    np.testing.assert_array_equal(codec.unpackb(batch.content)["z"], bfm.infer_goal(obs).numpy())


def test_tracking_from_clip_qpos_and_obs(client, bfm):
    backend = sim.make_backend(bfm.metadata["backend"])
    name = motions.clip_names()[0]
    clip = motions.load_clip(name).resample(1 / backend.control_dt)
    expected = bfm.infer_tracking(backend.observations_from_states(clip.qpos, clip.qvel)[1:]).numpy()
    answer = client.post("/infer/tracking", json={"clip": name}).json()
    assert answer["steps"] == len(expected) == len(clip) - 1
    np.testing.assert_array_equal(as_f32(answer["z"]), expected)
    raw = motions.load_clip(name)  # its qpos alone: the server resamples and differentiates as for the clip
    from_qpos = post_msgpack(client, "/infer/tracking", {"qpos": raw.qpos.astype(np.float32), "fps": raw.fps})
    np.testing.assert_allclose(codec.unpackb(from_qpos.content)["z"], expected, atol=1e-5)  # qpos sent as float32
    obs = f32(20, OBS, 5)
    np.testing.assert_array_equal(
        as_f32(client.post("/infer/tracking", json={"obs": obs.tolist()}).json()["z"]), bfm.infer_tracking(obs).numpy()
    )


def test_act_equals_model(client, bfm):
    obs, z = f32(5, OBS, 6), bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()
    answer = client.post("/act", json={"obs": obs.tolist(), "z": z[0].tolist()})
    np.testing.assert_array_equal(as_f32(answer.json()["action"]), bfm.act(obs, z).numpy())
    per_row = bfm.sample_z(5, torch.Generator().manual_seed(1)).numpy()
    packed = codec.unpackb(post_msgpack(client, "/act", {"obs": obs, "z": per_row}).content)["action"]
    np.testing.assert_array_equal(packed, bfm.act(obs, per_row).numpy())
    one = client.post("/act", json={"obs": obs[0].tolist(), "z": z[0].tolist()}).json()["action"]
    assert np.asarray(one).shape == (ACTION,)
    noisy = client.post("/act", json={"obs": obs.tolist(), "z": z[0].tolist(), "mean": False}).json()["action"]
    assert np.all(np.abs(noisy) <= 1) and not np.array_equal(as_f32(noisy), bfm.act(obs, z).numpy())


def test_value_equals_model(client, bfm):
    obs, action = f32(4, OBS, 7), np.clip(f32(4, ACTION, 8), -1, 1)
    zp, zr = (
        bfm.sample_z(4, torch.Generator().manual_seed(2)).numpy(),
        bfm.sample_z(1, torch.Generator().manual_seed(3)).numpy(),
    )
    body = {"obs": obs.tolist(), "action": action.tolist(), "z_policy": zp.tolist(), "z_reward": zr[0].tolist()}
    q = client.post("/value", json=body).json()["q"]
    np.testing.assert_array_equal(as_f32(q), bfm.q_value(obs, action, zp, zr).numpy())
    packed = codec.unpackb(post_msgpack(client, "/value", {**body, "obs": obs, "action": action}).content)["q"]
    np.testing.assert_array_equal(packed, bfm.q_value(obs, action, zp, zr).numpy())


def test_websocket_stream_json_and_msgpack(server, bfm):
    obs, z = f32(3, OBS, 9), bfm.sample_z(2, torch.Generator().manual_seed(4)).numpy()
    with connect(server.url.replace("http", "ws") + "/act/stream") as ws:
        ws.send(json.dumps({"obs": obs[0].tolist()}))
        assert "z" in json.loads(ws.recv())["error"]  # no z yet: an error frame, the stream goes on
        ws.send(json.dumps({"obs": obs[0].tolist(), "z": z[0].tolist()}))
        reply = json.loads(ws.recv())
        np.testing.assert_array_equal(as_f32(reply["action"]), bfm.act(obs[0], z[0]).numpy()[0])
        ws.send(codec.packb({"obs": obs[1]}))  # binary frame, z remembered
        reply = codec.unpackb(ws.recv())
        np.testing.assert_array_equal(reply["action"], bfm.act(obs[1], z[0]).numpy()[0])
        ws.send(codec.packb({"obs": obs[2], "z": z[1]}))  # z changed mid-stream
        np.testing.assert_array_equal(codec.unpackb(ws.recv())["action"], bfm.act(obs[2], z[1]).numpy()[0])
        ws.send(json.dumps({"obs": [1.0, 2.0]}))
        assert "67" in json.loads(ws.recv())["error"]
        ws.send(b"\xc1not msgpack")
        assert "error" in codec.unpackb(ws.recv())
        ws.send(json.dumps({"obs": obs[0].tolist()}))  # the changed z is the one remembered
        reply = json.loads(ws.recv())
        assert reply["step"] == 3
        np.testing.assert_array_equal(as_f32(reply["action"]), bfm.act(obs[0], z[1]).numpy()[0])


def test_websocket_stream_declines_compression_a_client_offers(server):
    # websockets offers permessage-deflate by default, as browsers do: float frames gain nothing from it.
    with connect(server.url.replace("http", "ws") + "/act/stream") as ws:
        assert ws.response.headers.get("Sec-WebSocket-Extensions") is None


def test_websocket_fast_path_frames_answer_as_the_checked_path(server, bfm):
    # Once z is set, a msgpack frame of one float32 observation skips validation: it must answer the same,
    # and anything else that looks like it (NaN, another dtype or width, a batch) must still be checked.
    obs, z = f32(2, OBS, 11), bfm.sample_z(1, torch.Generator().manual_seed(6)).numpy()[0]
    with connect(server.url.replace("http", "ws") + "/act/stream") as ws:
        ws.send(codec.packb({"obs": obs[0], "z": z}))
        checked = codec.unpackb(ws.recv())["action"]
        ws.send(codec.packb({"obs": obs[0]}))
        fast = codec.unpackb(ws.recv())["action"]
        np.testing.assert_array_equal(fast, checked)
        np.testing.assert_array_equal(fast, bfm.act(obs[0], z).numpy()[0])
        ws.send(codec.packb({"obs": obs[1].astype(np.float64)}))  # not float32: the checked path converts it
        np.testing.assert_array_equal(codec.unpackb(ws.recv())["action"], bfm.act(obs[1], z).numpy()[0])
        ws.send(codec.packb({"obs": obs}))  # a batch of two
        assert codec.unpackb(ws.recv())["action"].shape == (2, 21)
        bad = obs[0].copy()
        bad[3] = np.nan
        ws.send(codec.packb({"obs": bad}))
        assert "NaN" in codec.unpackb(ws.recv())["error"]
        ws.send(codec.packb({"obs": obs[0][:10]}))
        assert "67" in codec.unpackb(ws.recv())["error"]
        ws.send(codec.packb({"obs": obs[0]}))
        assert codec.unpackb(ws.recv())["step"] == 4  # four answered before, errors take no step


def test_openapi_and_docs(client):
    schema = client.get("/openapi.json").json()
    for path in (
        "/healthz",
        "/readyz",
        "/metrics",
        "/model",
        "/infer/reward",
        "/infer/goal",
        "/infer/tracking",
        "/act",
        "/value",
        "/rollout",
    ):
        assert path in schema["paths"], path
    assert "X-BFM-Rollout-Worker" in schema["paths"]["/rollout"]["post"]["responses"]["200"]["headers"]
    assert client.get("/docs").status_code == 200


def test_metrics_report_routes_batches_and_steps(client, server):
    replica = client.post("/act", json={"obs": [0.0] * OBS, "z": [1.0] * Z}).headers["x-bfm-replica"]
    answer = client.get("/metrics")
    assert answer.headers["x-bfm-replica"] == replica  # one replica here: the one that served /act
    text = answer.text
    samples = [line for line in text.splitlines() if line.startswith("bfm_")]
    act = ('method="POST"', 'route="/act"', 'status="200"', f'replica="{replica}"')
    assert any(line.startswith("bfm_requests_total{") and all(label in line for label in act) for line in samples)
    assert samples and all(f'replica="{replica}"' in line for line in samples)  # every series says whose it is
    for name in (
        "bfm_request_seconds_bucket",
        "bfm_act_batch_rows_bucket",
        "bfm_rollouts_in_flight",
        "bfm_sim_steps_total",
    ):
        assert name in text
