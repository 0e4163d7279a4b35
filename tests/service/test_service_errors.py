"""Bad input is a 4xx that says what was expected; auth, body cap and undecodable bodies are handled cleanly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bfm_client import codec
from service_helpers import post_msgpack
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

import sim
import sim.motions
import sim.poses

Z = [1.0] * 16
OBS = [0.0] * 67


@pytest.mark.parametrize(
    ("path", "body", "needle"),
    [
        ("/act", {"obs": [[0.0] * 66], "z": Z}, "(N, 67)"),
        ("/act", {"obs": OBS, "z": [1.0] * 15}, "(16,)"),
        ("/act", {"obs": [OBS, OBS], "z": [Z, Z, Z]}, "1 row or 2 rows"),
        ("/act", {"obs": [[0.0], [1.0, 2.0]], "z": Z}, "rectangular"),
        ("/act", {"obs": "x", "z": Z}, "array"),
        ("/act", {"obs": OBS, "z": Z, "extra": 1}, "extra"),
        ("/act", {"z": Z}, "obs"),
        ("/value", {"obs": [OBS, OBS], "action": [[0.0] * 21], "z_policy": Z, "z_reward": Z}, "2 rows"),
        ("/infer/reward", {"reward": "nope"}, "allowed: ['crouch'"),
        ("/infer/reward", {"reward": {"name": "walk", "params": {"speed": 1}}}, "unknown params"),
        ("/infer/reward", {"reward": {"combine": "xor", "terms": [{"name": "walk"}]}}, "unknown combine"),
        ("/infer/reward", {"reward": "walk", "samples": {"next_obs": [OBS], "reward": [1.0]}}, "exactly one"),
        ("/infer/reward", {"samples": {"next_obs": [OBS], "reward": [1.0, 2.0]}}, "one per next_obs row"),
        ("/infer/reward", {"reward": "walk", "weighted": True, "method": "lstsq"}, "contradicts"),
        ("/infer/reward", {"samples": {"next_obs": [OBS, OBS], "reward": [0.0, 0.0]}}, "all samples are zero"),
        (
            "/infer/reward",
            {"samples": {"next_obs": [OBS], "reward": [0.0]}, "method": "lstsq"},
            "all samples are zero",
        ),
        ("/infer/reward", {"reward": "stand", "method": "lstsq", "ridge": 0, "num_samples": 1}, "greater than 0"),
        ("/infer/reward", {"reward": "stand", "method": "lstsq", "ridge": 1e-30, "num_samples": 1}, "singular"),
        (
            "/infer/reward",
            {"samples": {"next_obs": [OBS], "reward": [1.0]}, "method": "lstsq", "ridge": 1e-30},
            "singular",
        ),
        ("/infer/goal", {"pose": "flying"}, "known poses"),
        ("/infer/goal", {"qpos": [0.0] * 27}, "(28,)"),
        ("/infer/goal", {}, "exactly one"),
        ("/infer/tracking", {"clip": "../../etc/passwd"}, "known clips"),
        ("/infer/tracking", {"qpos": [[0.0] * 28] * 3}, "fps"),
        ("/infer/tracking", {"qpos": [[0.0] * 28] * 3, "fps": 30}, "quaternion"),
        ("/rollout", {"z": Z, "steps": 100_000}, "at most 300"),
        ("/rollout", {"z": Z, "reward": "walk"}, "exactly one"),
        ("/rollout", {"z": Z, "init": {"pose": "nope"}}, "known poses"),
        ("/rollout", {"z": [Z, Z], "steps": 3}, "per-step z"),
        ("/rollout", {"goal": {"obs": [OBS, OBS]}, "steps": 2}, "one goal"),
        ("/rollout", {"goal": {"qpos": [[0.0] * 28] * 2}, "steps": 2}, "one goal"),
        ("/rollout", {"goal": {"pose": "t_pose", "qvel": [0.0] * 27}}, "qvel goes with qpos"),
        ("/rollout", {"z": Z, "init": {"pose": "t_pose", "qvel": [0.0] * 27}}, "qvel goes with qpos"),
        ("/rollout", {"reward": "walk", "weighted": True, "method": "plain"}, "contradicts"),
    ],
)
def test_bad_input_is_422_with_a_useful_message(client, path, body, needle):
    answer = client.post(path, json=body)
    assert answer.status_code == 422, answer.text
    assert needle in answer.json()["detail"], answer.json()["detail"]


def test_nan_and_infinity_are_refused_in_json_and_msgpack(client):
    raw = b'{"obs": [NaN, 1.0], "z": [1.0]}'
    answer = client.post("/act", content=raw, headers={"content-type": "application/json"})
    assert answer.status_code == 422 and "NaN" in answer.json()["detail"]
    obs = np.zeros(67, np.float32)
    obs[3] = np.inf
    answer = post_msgpack(client, "/act", {"obs": obs, "z": np.ones(16, np.float32)})
    assert answer.status_code == 422 and "NaN or infinite" in answer.json()["detail"]
    for huge in (b"1e39", b"1000000.1"):  # beyond float32, and beyond the schema's +/-1e6 (which keeps F finite)
        body = b'{"obs": [' + huge + b'], "z": [1.0]}'
        big = client.post("/act", content=body, headers={"content-type": "application/json"})
        assert big.status_code == 422 and "beyond +/-1e+06" in big.json()["detail"], big.text


def test_undecodable_bodies_are_400(client):
    answer = client.post("/act", content=b"\xc1\x00", headers={"content-type": codec.MSGPACK})
    assert answer.status_code == 400 and "msgpack" in answer.json()["detail"]
    fake = codec.packb({"obs": {"__ndarray__": True, "dtype": "|O", "shape": [1], "data": b"x"}})
    assert client.post("/act", content=fake, headers={"content-type": codec.MSGPACK}).status_code == 400
    answer = client.post("/act", content=b"{not json", headers={"content-type": "application/json"})
    assert 400 <= answer.status_code < 500


def test_unknown_route_is_a_json_404(client):
    answer = client.get("/nope")
    assert answer.status_code == 404 and answer.json()["detail"]


def test_deep_reward_composition_is_refused(client):
    spec = {"name": "walk"}
    for _ in range(20):
        spec = {"combine": "sum", "terms": [spec]}
    answer = client.post("/infer/reward", json={"reward": spec})
    assert answer.status_code == 422 and "nest" in answer.json()["detail"]


def test_api_key_protects_everything_but_health(strict_server, strict_client):
    import httpx

    with httpx.Client(base_url=strict_server.url) as anonymous:
        assert anonymous.get("/healthz").status_code == 200
        assert anonymous.get("/readyz").status_code == 200
        for path in ("/model", "/metrics", "/openapi.json"):
            assert anonymous.get(path).status_code == 401
        wrong = anonymous.post("/act", json={"obs": OBS, "z": Z}, headers={"X-API-Key": "wrong"})
        assert wrong.status_code == 401 and "X-API-Key" in wrong.json()["detail"]
    assert strict_client.get("/model").status_code == 200
    assert strict_client.post("/act", json={"obs": OBS, "z": Z}).status_code == 200


def test_an_oversized_websocket_message_closes_the_stream_with_1009(strict_server):
    url = strict_server.url.replace("http", "ws") + "/act/stream"
    with connect(url, additional_headers={"X-API-Key": "test-key-0123456789"}) as ws:
        ws.send(json.dumps({"obs": [0.0] * 20_000, "z": Z}))  # over the strict server's 64 KiB max_body_bytes
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009


def test_websocket_needs_the_api_key(strict_server):
    url = strict_server.url.replace("http", "ws") + "/act/stream"
    with pytest.raises((ConnectionClosed, Exception)), connect(url) as ws:
        ws.send(json.dumps({"obs": OBS, "z": Z}))
        ws.recv()
    with connect(url, additional_headers={"X-API-Key": "test-key-0123456789"}) as ws:
        ws.send(json.dumps({"obs": OBS, "z": Z}))
        assert len(json.loads(ws.recv())["action"]) == 21


def test_oversized_bodies_are_413(strict_client):
    big = {"samples": {"next_obs": [[0.5] * 67] * 2000, "reward": [1.0] * 2000}}
    answer = strict_client.post("/infer/reward", json=big)
    assert answer.status_code == 413 and "max_body_bytes" in answer.json()["detail"]
    arrays = {"samples": {"next_obs": np.zeros((2000, 67), np.float32), "reward": np.ones(2000, np.float32)}}
    packed = strict_client.post("/infer/reward", content=codec.packb(arrays), headers={"content-type": codec.MSGPACK})
    assert packed.status_code == 413 and "65536 bytes" in packed.json()["detail"]

    def chunked():  # no Content-Length: the cap is enforced while the body arrives
        yield b'{"obs": ['
        for _ in range(20_000):
            yield b"0.5,"
        yield b'0], "z": [1]}'

    answer = strict_client.post("/act", content=chunked(), headers={"content-type": "application/json"})
    assert answer.status_code == 413 and answer.headers["content-type"] == "application/json"
    assert strict_client.get("/healthz").status_code == 200


def test_without_an_inference_buffer_reward_by_name_is_a_clear_4xx(tiny_checkpoint, tmp_path):
    import shutil

    import httpx

    from service.settings import Settings
    from service.testing import serve_in_thread

    folder = tmp_path / "no_buffer"
    shutil.copytree(tiny_checkpoint, folder)
    (folder / "inference_buffer.safetensors").unlink()
    with serve_in_thread(Settings(checkpoint=folder, port=0)) as server, httpx.Client(base_url=server.url) as client:
        answer = client.post("/infer/reward", json={"reward": "walk"})
        assert answer.status_code == 422 and "no inference buffer" in answer.json()["detail"]
        assert client.get("/model").json()["inference_buffer_size"] == 0
        samples = {"samples": {"next_obs": [OBS, OBS], "reward": [0.0, 1.0]}}
        assert client.post("/infer/reward", json=samples).status_code == 200


def test_a_bug_is_a_json_500_without_traceback_and_the_connection_survives(client, monkeypatch):
    from service import tasks

    def bug(*args):
        raise RuntimeError("internal detail that must not leak")

    monkeypatch.setattr(tasks, "goal", bug)
    answer = client.post("/infer/goal", json={"pose": "t_pose"})
    assert answer.status_code == 500
    assert answer.json() == {"detail": "internal error; the server log has the details"}
    assert "leak" not in answer.text and "Traceback" not in answer.text
    assert client.get("/healthz").status_code == 200  # same keep-alive connection


class _FewerCapabilities:
    """The same simulation, declaring one init, no poses and no clips: the service must ask, not assume."""

    inits = ("default",)

    def __init__(self, backend):
        self._backend = backend
        self.poses = sim.poses.PoseLibrary(lambda: backend.model, {})
        self.clips = sim.motions.ClipLibrary(backend.model, None)

    def __getattr__(self, name):
        return getattr(self._backend, name)


def test_the_service_lists_and_accepts_only_what_the_backend_declares(tiny_checkpoint):
    import httpx

    from service.settings import Settings
    from service.testing import serve_in_thread

    with serve_in_thread(Settings(checkpoint=tiny_checkpoint, port=0)) as server:
        state = server.app.state.service
        state.backend = _FewerCapabilities(state.backend)
        with httpx.Client(base_url=server.url) as client:
            info = client.get("/model").json()
            assert info["poses"] == [] and info["clips"] == [] and info["inits"] == ["default"]
            for path, body, listed in [
                ("/infer/goal", {"pose": "t_pose"}, "known poses: []"),
                ("/infer/tracking", {"clip": "squat"}, "known clips: []"),
                ("/rollout", {"z": Z, "init": "fall", "steps": 2}, "its inits: ['default']"),
                ("/rollout", {"z": Z, "init": {"pose": "t_pose"}, "steps": 2}, "known poses: []"),
            ]:
                answer = client.post(path, json=body)
                assert answer.status_code == 422, (path, body, answer.text)
                assert listed in answer.json()["detail"], answer.text
                assert answer.headers["content-type"].startswith("application/json")  # no stream started
            assert client.post("/rollout", json={"z": Z, "steps": 2}).status_code == 200
