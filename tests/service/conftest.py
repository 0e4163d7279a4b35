"""Fixtures of the service tests: real uvicorn servers on free loopback ports, clients, the same model in-process."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

import model
from service.settings import Settings
from service.testing import RunningServer, free_port, serve_in_thread

API_KEY = "test-key-0123456789"


@pytest.fixture(scope="session")
def server(tiny_checkpoint) -> Iterator[RunningServer]:
    """The default configuration (no API key), with limits small enough for fast fuzzing."""
    settings = Settings(
        checkpoint=tiny_checkpoint, port=free_port(), max_steps=300, rollout_workers=2, act_batch_window_ms=2.0
    )
    with serve_in_thread(settings) as running:
        yield running


@pytest.fixture(scope="session")
def strict_server(tiny_checkpoint) -> Iterator[RunningServer]:
    """API key, a small body cap, one rollout worker, a long batching window (deterministic batching), and a
    z cache of two entries (eviction is observable)."""
    settings = Settings(
        checkpoint=tiny_checkpoint,
        z_cache_size=2,
        port=free_port(),
        api_key=API_KEY,
        max_body_bytes=64 * 1024,
        rollout_workers=1,
        act_batch_window_ms=100.0,
        max_steps=5000,
        retry_after_s=2,
    )
    with serve_in_thread(settings) as running:
        yield running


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
