"""POST /act's fast path (service/fast_act.py) answers exactly as the FastAPI route does: the same bits for
good bodies, the same status and message for bad ones, the same headers, whichever content type is sent."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import torch
from bfm_client import codec
from service_helpers import default_settings, f32

from service.testing import serve_in_thread

OBS, Z = 67, 16
PER_ANSWER = {"date", "server-timing", "x-bfm-replica"}  # headers that differ between any two answers


@pytest.fixture(scope="module")
def checked(tiny_checkpoint) -> Iterator[httpx.Client]:
    """A server with no fast path: every POST /act goes through the FastAPI route."""
    with (
        serve_in_thread(default_settings(tiny_checkpoint), fast_act=False) as running,
        httpx.Client(base_url=running.url, timeout=30) as client,
    ):
        yield client


def _z(rows: int = 1, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(rows, Z)).astype(np.float32)


def _json(payload: object) -> tuple[bytes, str]:
    return json.dumps(payload).encode(), codec.JSON


def _packed(payload: object) -> tuple[bytes, str]:
    return codec.packb(payload), codec.MSGPACK


def _post(client: httpx.Client, body: tuple[bytes, str], accept: str | None = None, **headers: str) -> httpx.Response:
    content, content_type = body
    sent = {"content-type": content_type, **({"accept": accept} if accept else {}), **headers}
    return client.post("/act", content=content, headers=sent)


def _same_answer(fast: httpx.Response, route: httpx.Response) -> None:
    assert fast.status_code == route.status_code, (fast.text, route.text)
    assert fast.content == route.content  # bit for bit: arrays and error messages alike
    assert {k: v for k, v in fast.headers.items() if k not in PER_ANSWER} == {
        k: v for k, v in route.headers.items() if k not in PER_ANSWER
    }
    assert set(fast.headers) >= PER_ANSWER  # the middlewares still ran around the fast path


OBS_1, OBS_3 = f32(1, OBS, 1)[0], f32(3, OBS, 2)
GOOD = {
    "JSON, one row": _json({"obs": OBS_1.tolist(), "z": _z()[0].tolist()}),
    "JSON, a batch under one z": _json({"obs": OBS_3.tolist(), "z": _z()[0].tolist()}),
    "JSON, a z per row, mean given": _json({"obs": OBS_3.tolist(), "z": _z(3).tolist(), "mean": True}),
    "JSON, integers": _json({"obs": [1] * OBS, "z": [2] * Z}),
    "msgpack, float32": _packed({"obs": OBS_1, "z": _z()[0]}),
    "msgpack, float64 and int arrays": _packed({"obs": OBS_3.astype(np.float64), "z": np.arange(Z)}),
    "msgpack, plain lists": _packed({"obs": OBS_1.tolist(), "z": _z()[0].tolist()}),
    "msgpack, a z per row": _packed({"obs": OBS_3, "z": _z(3, seed=5)}),
}


@pytest.mark.parametrize("accept", [None, codec.MSGPACK, codec.JSON])
@pytest.mark.parametrize("name", GOOD)
def test_good_bodies_get_the_same_bits_from_the_fast_path_and_the_route(client, checked, bfm, name, accept):
    fast, route = _post(client, GOOD[name], accept), _post(checked, GOOD[name], accept)
    _same_answer(fast, route)
    assert fast.status_code == 200
    action = codec.unpackb(fast.content)["action"] if accept == codec.MSGPACK else fast.json()["action"]
    request = codec.unpackb(GOOD[name][0]) if GOOD[name][1] == codec.MSGPACK else json.loads(GOOD[name][0])
    obs = np.asarray(request["obs"], np.float32)
    expected = bfm.act(obs, np.asarray(request["z"], np.float32)).numpy()
    np.testing.assert_array_equal(np.asarray(action, np.float32), expected[0] if obs.ndim == 1 else expected)


def _with(array: np.ndarray, index: int, value: float) -> np.ndarray:
    changed = array.copy()
    changed[index] = value
    return changed


BAD = {
    "obs too short": _json({"obs": [0.0] * (OBS - 1), "z": [1.0] * Z}),
    "z too long, msgpack": _packed({"obs": OBS_1, "z": np.ones(Z + 1, np.float32)}),
    "z rows not matching obs rows": _packed({"obs": OBS_3, "z": _z(2)}),
    "3-D obs": _packed({"obs": OBS_3[None], "z": _z()[0]}),
    "too many rows": _packed({"obs": np.zeros((1025, OBS), np.float32), "z": _z()[0]}),
    "NaN literal in JSON": (b'{"obs": [NaN' + b", 0.0" * (OBS - 1) + b'], "z": [1.0]}', codec.JSON),
    "NaN in msgpack": _packed({"obs": _with(OBS_1, 3, np.nan), "z": _z()[0]}),
    "infinity in msgpack": _packed({"obs": OBS_1, "z": _with(_z()[0], 0, -np.inf)}),
    "beyond 1e6": _json({"obs": [2e6] * OBS, "z": [1.0] * Z}),
    "booleans (wrong dtype)": _packed({"obs": np.ones(OBS, bool), "z": _z()[0]}),
    "strings (wrong dtype)": _json({"obs": ["0"] * OBS, "z": [1.0] * Z}),
    "object dtype refused by the codec": _packed(
        {"obs": {"__ndarray__": True, "dtype": "|O", "shape": [1], "data": b"x" * 8}}
    ),
    "bad JSON": (b'{"obs": [0.0,', codec.JSON),
    "bad msgpack": (b"\xc1\x00", codec.MSGPACK),
    "missing z": _json({"obs": OBS_1.tolist()}),
    "missing obs, msgpack": _packed({"z": _z()[0]}),
    "an extra field": _json({"obs": OBS_1.tolist(), "z": [1.0] * Z, "temperature": 1}),
    "mean not a boolean": _json({"obs": OBS_1.tolist(), "z": [1.0] * Z, "mean": "sometimes"}),
    "not an object": _json([OBS_1.tolist()]),
    "empty body": (b"", codec.JSON),
    "another content type": (json.dumps({"obs": OBS_1.tolist(), "z": [1.0] * Z}).encode(), "text/plain"),
    "JSON with a charset": (json.dumps({"obs": [0.0] * 3, "z": [1.0] * Z}).encode(), "application/json; charset=utf-8"),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_bodies_get_the_same_error_from_the_fast_path_and_the_route(client, checked, name):
    fast, route = _post(client, BAD[name]), _post(checked, BAD[name])
    _same_answer(fast, route)
    assert fast.status_code in (400, 422), fast.text
    assert fast.json()["detail"]


def test_unparseable_bodies_are_400_and_schema_invalid_ones_422_on_both_paths(client, checked):
    for server in (client, checked):
        assert _post(server, BAD["bad JSON"]).status_code == 400
        assert _post(server, BAD["bad msgpack"]).status_code == 400
        assert _post(server, BAD["missing z"]).status_code == 422
        assert _post(server, BAD["NaN literal in JSON"]).status_code == 422


def test_the_stochastic_policy_answers_on_both_paths(client, checked):
    body = _packed({"obs": OBS_3, "z": _z()[0], "mean": False})
    for server in (client, checked):
        action = codec.unpackb(_post(server, body, codec.MSGPACK).content)["action"]
        assert action.shape == (3, 21) and np.all(np.abs(action) <= 1)


def test_other_methods_and_paths_are_left_to_the_router(client, checked):
    for server in (client, checked):
        assert server.get("/act").status_code == 405
        assert server.put("/act", json={}).status_code == 405
    slash = [server.post("/act/", json={}, follow_redirects=False) for server in (client, checked)]
    assert slash[0].status_code == slash[1].status_code == 307  # to /act, on each server's own port


def test_a_chunked_body_over_the_cap_is_a_json_413_through_the_fast_path(strict_server, strict_client):
    def chunks() -> Iterator[bytes]:  # no Content-Length: the cap can only be found while reading
        yield b'{"obs": ['
        for _ in range(20_000):
            yield b"0.0, "
        yield b'0.0], "z": [1.0]}'

    answer = strict_client.post("/act", content=chunks(), headers={"content-type": codec.JSON})
    assert answer.status_code == 413 and "max_body_bytes" in answer.json()["detail"], answer.text


def test_fast_path_answers_are_counted_under_the_act_route(client, server, bfm):
    before = server.metric("bfm_requests_total", client, '{method="POST",route="/act",status="200"}')
    z = bfm.sample_z(1, torch.Generator().manual_seed(0)).numpy()[0]
    for _ in range(3):
        assert _post(client, _packed({"obs": OBS_1, "z": z})).status_code == 200
    after = server.metric("bfm_requests_total", client, '{method="POST",route="/act",status="200"}')
    assert after - before == 3
