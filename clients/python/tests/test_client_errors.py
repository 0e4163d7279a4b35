"""Failures become the client's exceptions: the server's status and message, connection failures, timeouts."""

from __future__ import annotations

import asyncio
import socket

import httpx
import numpy as np
import pytest
from bfm_client import AsyncClient, BFMError, Client, ConnectionFailed, ServerError, Timeout


@pytest.fixture(scope="module")
def client(server):
    with Client(server.url) as client:
        yield client


def test_a_bad_shape_is_a_422_with_the_servers_message(client):
    with pytest.raises(ServerError) as caught:
        client.act(np.zeros(5), np.zeros(16))
    assert caught.value.status == 422 and "obs: expected" in caught.value.message and "[5]" in caught.value.message
    assert isinstance(caught.value, BFMError)


def test_validation_errors_carry_the_fields(client):
    with pytest.raises(ServerError) as caught:
        client.infer_goal()  # none of pose, qpos, obs
    assert caught.value.status == 422 and "exactly one of" in caught.value.message and caught.value.errors


def test_unknown_names_and_bad_rewards_are_explained(client):
    with pytest.raises(ServerError, match="unknown pose 'nope'"):
        client.infer_goal("nope")
    with pytest.raises(ServerError, match="unknown params"):
        client.infer_reward(reward={"name": "walk", "params": {"speed": 2}})
    with pytest.raises(ServerError, match="NaN"):
        client.act(np.full(67, np.nan), np.zeros(16))
    with pytest.raises(ServerError) as caught:
        list(client.rollout(reward="walk", steps=10_000))
    assert caught.value.status == 422 and "steps" in caught.value.message


def test_stream_errors_raise_and_the_stream_goes_on(client):
    with client.act_stream() as stream:
        with pytest.raises(ServerError, match="send z"):
            stream.send(np.zeros(67))
        assert stream.send(np.zeros(67), z=np.zeros(16)).shape == (21,)


def test_api_key(locked_server):
    with Client(locked_server.url) as anonymous:
        assert anonymous.health() == "ok"  # health is open
        with pytest.raises(ServerError) as caught:
            anonymous.model_info()
        assert caught.value.status == 401 and "X-API-Key" in caught.value.message
        with pytest.raises(ServerError) as ws:
            anonymous.act_stream(np.zeros(16)).__enter__()
        assert ws.value.status == 403
    with Client(locked_server.url, api_key=locked_server.api_key) as client:
        assert client.model_info().z_dim == 16
        with client.act_stream(np.zeros(16)) as stream:
            assert stream.send(np.zeros(67)).shape == (21,)


def _closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_connection_failures_are_retried_then_raised():
    attempts = []

    def refuse(request: httpx.Request) -> httpx.Response:
        attempts.append(request.url.path)
        raise httpx.ConnectError("refused", request=request)

    with (
        Client("http://127.0.0.1:9", retries=2, transport=httpx.MockTransport(refuse)) as client,
        pytest.raises(ConnectionFailed) as caught,
    ):
        client.model_info()
    assert len(attempts) == 3 and isinstance(caught.value.__cause__, httpx.ConnectError)
    with Client(f"http://127.0.0.1:{_closed_port()}", retries=1) as client:
        with pytest.raises(ConnectionFailed):
            client.health()
        with pytest.raises(ConnectionFailed):
            client.act_stream(np.zeros(16)).__enter__()


def test_only_idempotent_calls_are_resent_after_a_dropped_connection():
    attempts = []

    def drop(request: httpx.Request) -> httpx.Response:
        attempts.append(request.url.path)
        if len(attempts) % 2:
            raise httpx.RemoteProtocolError("dropped", request=request)
        return httpx.Response(200, json={"action": [0.5] * 21})

    with Client("http://x", retries=3, transport=httpx.MockTransport(drop)) as client:
        assert client.act(np.zeros(67), np.zeros(16)).tolist() == [0.5] * 21  # resent once
        attempts.clear()
        with pytest.raises(ConnectionFailed):
            list(client.rollout(reward="walk"))  # a rollout is never resent: it may have started
    assert attempts == ["/rollout"]


def test_timeouts():
    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    with Client("http://x", transport=httpx.MockTransport(slow)) as client, pytest.raises(Timeout):
        client.ready()


def test_a_refused_first_frame_does_not_lose_z(client):
    with client.act_stream(np.zeros(16)) as stream:
        with pytest.raises(ServerError, match="NaN"):
            stream.send(np.full(67, np.nan))  # refused by validation: the server drops this frame's z
        assert stream.send(np.zeros(67)).shape == (21,)
        assert stream.send(np.zeros(67)).shape == (21,) and stream.step == 2


def test_async_errors(server):
    async def session():
        async with AsyncClient(server.url) as client:
            with pytest.raises(ServerError, match="unknown clip"):
                await client.infer_tracking("nope")
            async with client.act_stream(np.zeros(16)) as stream:
                with pytest.raises(ServerError, match="NaN"):
                    await stream.send(np.full(67, np.nan))
                assert (await stream.send(np.zeros(67))).shape == (21,)
        async with AsyncClient(f"http://127.0.0.1:{_closed_port()}", retries=0) as client:
            with pytest.raises(ConnectionFailed):
                await client.model_info()

    asyncio.run(session())
