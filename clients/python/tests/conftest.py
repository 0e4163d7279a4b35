"""Fixtures of the client tests: the repository's tiny checkpoint served by a real uvicorn on 127.0.0.1."""

from __future__ import annotations

import importlib.util
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
API_KEY = "test-key"


def _root_conftest():
    # The tiny checkpoint fixture lives in the repository's tests/conftest.py, which pytest only applies to
    # tests/; load it once more here instead of copying it.
    spec = importlib.util.spec_from_file_location("_bfm_root_conftest", REPO / "tests" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tiny_checkpoint = _root_conftest().tiny_checkpoint


@dataclass
class Served:
    url: str
    checkpoint: Path
    api_key: str | None = None


def _serve(checkpoint: Path, api_key: str | None = None) -> Iterator[Served]:
    import uvicorn

    from service.main import create_app
    from service.settings import Settings

    settings = Settings(checkpoint=checkpoint, api_key=api_key, max_steps=500, act_batch_window_ms=0.0)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings), log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the test server did not start")
        time.sleep(0.05)
    try:
        yield Served(f"http://127.0.0.1:{port}", checkpoint, api_key)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()


@pytest.fixture(scope="session")
def server(tiny_checkpoint) -> Iterator[Served]:
    yield from _serve(tiny_checkpoint)


@pytest.fixture(scope="session")
def locked_server(tiny_checkpoint) -> Iterator[Served]:
    """The same checkpoint behind an API key."""
    yield from _serve(tiny_checkpoint, API_KEY)
