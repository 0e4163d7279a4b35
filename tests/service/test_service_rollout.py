"""Rollouts: streamed frames and summary, msgpack stream, .rrd recordings that rerun verifies, cancellation, 503."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import msgpack
import numpy as np
import pytest
import torch
from bfm_client import codec

import sim

Z = [1.0] * 16


def frames_and_summary(answer: httpx.Response) -> tuple[list[dict], dict]:
    lines = [json.loads(line) for line in answer.text.splitlines()]
    assert lines[-1]["type"] == "summary"
    assert all(line["type"] == "frame" for line in lines[:-1])
    return lines[:-1], lines[-1]


def test_rollout_streams_the_requested_frames_and_a_summary(client):
    answer = client.post("/rollout", json={"reward": "stand", "steps": 40, "seed": 1})
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("application/x-ndjson")
    frames, summary = frames_and_summary(answer)
    assert [f["step"] for f in frames] == list(range(40))
    assert frames[0]["time"] == pytest.approx(0.025) and len(frames[0]["qpos"]) == 28 and len(frames[0]["action"]) == 21
    assert summary["steps"] == 40 and summary["status"] == "done" and summary["steps_per_s"] > 0
    assert summary["return"] == pytest.approx(sum(f["reward"] for f in frames))


def test_rollout_matches_the_same_loop_in_process(client, bfm):
    z = bfm.sample_z(1, torch.Generator().manual_seed(5)).numpy()[0]
    frames, _ = frames_and_summary(client.post("/rollout", json={"z": z.tolist(), "steps": 10, "init": "default"}))
    backend = sim.make_backend(bfm.metadata["backend"])
    obs = backend.reset(init="default")
    for frame in frames:
        action = bfm.act(obs, z).numpy()[0]
        obs = backend.step(action)
        np.testing.assert_array_equal(np.float32(frame["action"]), action)
        np.testing.assert_allclose(frame["qpos"], backend.get_state()[0], atol=1e-12)


def test_rollout_task_forms(client):
    for task in (
        {"goal": {"pose": "t_pose"}},
        {"tracking": {"clip": "squat"}, "steps": 12},
        {"z": [Z] * 5, "score": "stand"},
        {"reward": "walk", "method": "lstsq", "init": "fall", "steps": 5},
        {"z": Z, "init": {"pose": "crouch"}, "steps": 5, "mean": False, "seed": 2},
    ):
        answer = client.post("/rollout", json=task)
        assert answer.status_code == 200, (task, answer.text)
        frames, summary = frames_and_summary(answer)
        assert summary["status"] == "done" and len(frames) == summary["steps"]
    _, summary = frames_and_summary(client.post("/rollout", json={"z": [Z] * 5, "score": "stand"}))
    assert summary["steps"] == 5 and summary["return"] is not None


def test_rollout_in_msgpack_is_a_stream_of_messages(client):
    answer = client.post("/rollout", json={"z": Z, "steps": 7}, headers={"accept": codec.MSGPACK})
    assert answer.headers["content-type"] == codec.MSGPACK
    unpacker = msgpack.Unpacker(
        raw=False, object_hook=lambda o: codec.unpackb(codec.packb(o)) if "__ndarray__" in o else o
    )
    unpacker.feed(answer.content)
    items = list(unpacker)
    assert len(items) == 8 and items[-1]["type"] == "summary"
    assert items[0]["qpos"].dtype == np.float64 and items[0]["action"].shape == (21,)


def _rerun() -> list[str]:
    cli = Path(sys.executable).parent / "rerun"
    return [str(cli)] if cli.exists() else [sys.executable, "-m", "rerun"]


def test_rrd_rollout_passes_rerun_verify(client, tmp_path):
    answer = client.post("/rollout", json={"reward": "walk", "steps": 30, "format": "rrd"})
    assert answer.status_code == 200 and answer.headers["content-type"] == "application/octet-stream"
    file = tmp_path / "rollout.rrd"
    file.write_bytes(answer.content)
    result = subprocess.run(
        [*_rerun(), "rrd", "verify", str(file)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr
    printed = subprocess.run(
        [*_rerun(), "rrd", "stats", str(file)], capture_output=True, text=True, timeout=60, check=False
    )
    from rerun.chunk import RrdReader

    reader = RrdReader(file)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    entities = {chunk.entity_path for chunk in reader.stream()}
    assert {"/world/torso", "/actions", "/reward/step", "/task"} <= entities, (entities, printed.stdout)


def test_disconnect_mid_stream_cancels_the_rollout(server, client):
    cancelled_before = server.metric("bfm_rollouts_total", client, '{status="cancelled"}')
    with (
        httpx.Client(base_url=server.url, timeout=30) as other,
        other.stream("POST", "/rollout", json={"z": Z, "steps": 300}) as answer,
    ):
        lines = answer.iter_lines()  # kept: dropping the iterator would close the connection early
        assert json.loads(next(lines))["type"] == "frame"
        time.sleep(0.1)
        assert server.metric("bfm_rollouts_in_flight", client) == 1
    started = time.monotonic()
    while server.metric("bfm_rollouts_in_flight", client) > 0:
        assert time.monotonic() - started < 1.0, "the rollout did not stop within a second"
        time.sleep(0.02)
    assert server.metric("bfm_rollouts_total", client, '{status="cancelled"}') == cancelled_before + 1


def test_full_pool_answers_503_with_retry_after(strict_server, strict_client):
    with (
        httpx.Client(base_url=strict_server.url, timeout=30, headers=strict_client.headers) as other,
        other.stream("POST", "/rollout", json={"z": Z, "steps": 5000}) as answer,
    ):
        lines = answer.iter_lines()
        next(lines)
        started = time.monotonic()
        busy = strict_client.post("/rollout", json={"z": Z, "steps": 5})
        assert time.monotonic() - started < 1.0
        assert busy.status_code == 503 and busy.headers["retry-after"] == "2"
        assert "busy" in busy.json()["detail"]
    deadline = time.monotonic() + 2
    while strict_client.post("/rollout", json={"z": Z, "steps": 2}).status_code == 503:
        assert time.monotonic() < deadline
        time.sleep(0.05)


def test_disconnect_while_recording_cancels_too(strict_server, strict_client):
    with (
        httpx.Client(base_url=strict_server.url, headers=strict_client.headers, timeout=0.5) as impatient,
        pytest.raises(httpx.ReadTimeout),
    ):
        impatient.post("/rollout", json={"z": Z, "steps": 5000, "format": "rrd"})
    deadline = time.monotonic() + 1.5
    while strict_server.metric("bfm_rollouts_in_flight", strict_client) > 0:
        assert time.monotonic() < deadline, "the recording rollout did not stop after the client left"
        time.sleep(0.02)


@pytest.mark.skipif(shutil.which("true") is None, reason="needs a POSIX shell")
def test_unstable_physics_ends_with_a_summary_not_an_error(client):
    qpos = np.array(sim.get_pose("standing")[0])
    qvel = np.full(27, 1e4)  # absurd velocities: MuJoCo goes unstable at once
    answer = client.post("/rollout", json={"z": Z, "steps": 50, "init": {"qpos": qpos.tolist(), "qvel": qvel.tolist()}})
    assert answer.status_code == 200
    _, summary = frames_and_summary(answer)
    assert summary["status"] in ("unstable", "done")


def test_shutdown_is_not_held_by_a_client_that_stopped_reading(tiny_checkpoint):
    import socket

    from service.settings import Settings
    from service.testing import serve_in_thread

    servers = serve_in_thread(Settings(checkpoint=tiny_checkpoint, port=0, max_steps=100_000, graceful_shutdown_s=0.5))
    server = servers.__enter__()
    pool = server.app.state.service.rollouts
    with socket.create_connection(("127.0.0.1", server.settings.port)) as sock:
        body = json.dumps({"z": Z, "steps": 100_000}).encode()
        head = (
            "POST /rollout HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        )
        sock.sendall(head.encode() + body)
        time.sleep(0.5)  # never read: the worker fills the channel and waits on it
        assert pool.in_flight == 1
        started = time.monotonic()
        servers.__exit__(None, None, None)  # stops the server
        assert time.monotonic() - started < 5
    assert pool.in_flight == 0


def test_a_client_gone_before_the_stream_starts_frees_the_worker(server):
    import asyncio

    # A server on ASGI spec 2.4 reports a client already gone by raising from send: Starlette then never starts
    # the body generator, so the rollout must be cancelled by the response itself.
    body = json.dumps({"z": Z, "steps": 300}).encode()  # more frames than the channel holds
    scope = {
        "type": "http",
        "asgi": {"version": "3.0", "spec_version": "2.4"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/rollout",
        "raw_path": b"/rollout",
        "query_string": b"",
        "root_path": "",
        "headers": [(b"content-type", b"application/json")],
        "client": ("127.0.0.1", 1),
        "server": ("127.0.0.1", 80),
    }
    messages = [{"type": "http.request", "body": body, "more_body": False}]

    async def receive():
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message):
        if message["type"] == "http.response.start":
            raise OSError("the client is gone")

    async def request_and_leave():
        pool = server.app.state.service.rollouts
        await server.app(scope, receive, send)
        deadline = time.monotonic() + 2.0
        while pool.in_flight > 0:
            assert time.monotonic() < deadline, "a rollout whose client left holds its worker"
            await asyncio.sleep(0.02)

    asyncio.run(request_and_leave())
