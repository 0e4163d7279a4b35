"""bench/loadgen.py: wrk where installed, the asyncio clients otherwise, and the report names which one ran."""

from __future__ import annotations

import shutil

import httpx
import numpy as np
import pytest
from bfm_client import codec

from bench import loadgen
from service.settings import Settings
from service.testing import serve_in_thread


@pytest.fixture(scope="module")
def server(tiny_checkpoint):
    with serve_in_thread(Settings(checkpoint=tiny_checkpoint, port=0, rollout_workers=1)) as running:
        yield running


def _requests(server) -> float:
    """POST /act requests the server has answered 200 so far."""
    with httpx.Client() as client:
        return server.metric("bfm_requests_total", client, '{method="POST",route="/act",status="200"}')


BODY = codec.packb({"obs": np.zeros(67, np.float32), "z": np.ones(16, np.float32)})


def test_without_wrk_the_asyncio_clients_run_and_say_so(server, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert "rawhttp" in loadgen.generator() and "not installed" in loadgen.generator()
    before = _requests(server)
    load = loadgen.act_load(server.settings.port, BODY, connections=2, seconds=0.3)
    answered = _requests(server) - before
    assert answered > 0 and load.requests_per_s == pytest.approx(answered / 0.3, rel=0.5)
    assert 0 < load.p50_s <= load.p90_s


@pytest.mark.skipif(shutil.which("wrk") is None, reason="wrk is not installed (apt-get install wrk)")
def test_wrk_runs_whole_seconds_and_counts_what_the_server_answered(server):
    assert loadgen.generator().startswith("wrk ")
    before = _requests(server)
    load = loadgen.act_load(server.settings.port, BODY, connections=2, seconds=0.2)  # run for one second
    answered = _requests(server) - before
    assert load.requests_per_s == pytest.approx(answered, rel=0.2)  # wrk's count is the server's
    assert 0 < load.p50_s <= load.p90_s


@pytest.mark.skipif(shutil.which("wrk") is None, reason="wrk is not installed (apt-get install wrk)")
def test_wrk_reports_refused_requests_as_a_failure(server):
    with pytest.raises(RuntimeError, match="failed"):
        loadgen.act_load(server.settings.port, codec.packb({"obs": [1.0]}), connections=1, seconds=1)
