"""Fixtures of the service tests: real uvicorn servers on free loopback ports, clients, the same model in-process."""

from __future__ import annotations

import re
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
import uvicorn

import model
from service.main import create_app
from service.settings import Settings

API_KEY = "test-key-0123456789"


@dataclass
class RunningServer:
    url: str
    settings: Settings
    app: object

    def metric(self, name: str, client: httpx.Client, labels: str = "") -> float:
        """One sample of /metrics (0 if absent), e.g. metric("bfm_rollouts_in_flight")."""
        text = client.get(f"{self.url}/metrics").text
        any_labels = r"(?:\{[^}]*\})?"
        pattern = "^" + re.escape(name) + (re.escape(labels) if labels else any_labels) + r" ([0-9.e+-]+)$"
        return sum(float(m.group(1)) for m in re.finditer(pattern, text, re.MULTILINE))


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def serve(settings: Settings) -> Iterator[RunningServer]:
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host="127.0.0.1",
        port=settings.port,
        log_level="warning",
        ws_max_size=settings.max_body_bytes,
        timeout_graceful_shutdown=settings.graceful_shutdown_s,
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name=f"uvicorn-{settings.port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the test server did not start")
        time.sleep(0.02)
    try:
        yield RunningServer(f"http://127.0.0.1:{settings.port}", settings, app)
    finally:
        server.should_exit = True
        thread.join(timeout=30)


@pytest.fixture(scope="session")
def server(tiny_checkpoint) -> Iterator[RunningServer]:
    """The default configuration (no API key), with limits small enough for fast fuzzing."""
    settings = Settings(
        checkpoint=tiny_checkpoint, port=free_port(), max_steps=300, rollout_workers=2, act_batch_window_ms=2.0
    )
    yield from serve(settings)


@pytest.fixture(scope="session")
def strict_server(tiny_checkpoint) -> Iterator[RunningServer]:
    """API key, a small body cap, one rollout worker and a long batching window (deterministic batching)."""
    settings = Settings(
        checkpoint=tiny_checkpoint,
        port=free_port(),
        api_key=API_KEY,
        max_body_bytes=64 * 1024,
        rollout_workers=1,
        act_batch_window_ms=100.0,
        max_steps=5000,
        retry_after_s=2,
    )
    yield from serve(settings)


@pytest.fixture(scope="session")
def client(server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=30) as c:
        yield c


@pytest.fixture(scope="session")
def strict_client(strict_server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=strict_server.url, timeout=30, headers={"X-API-Key": API_KEY}) as c:
        yield c


@pytest.fixture(scope="session")
def bfm(tiny_checkpoint) -> model.BFM:
    """The served model, loaded again in-process: the reference for every number the server answers."""
    return model.load(tiny_checkpoint)
