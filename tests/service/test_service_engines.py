"""The service's contract on every engine: the same test functions, against uvicorn and against Ray Serve replicas
(bulk inference on the replica's lane, and on a Ray actor).

Importing a test function here collects it again in this module, where `server` and `strict_server` (and the
clients built on them) are the fixtures below, parametrised by engine; the bodies stay where they are.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from service_helpers import API_KEY, ENGINES, default_settings, serve_on, strict_settings
from test_service_api import (  # noqa: F401 (collected here again)
    test_act_equals_model,
    test_goal_from_pose_qpos_and_obs,
    test_health_and_readiness,
    test_metrics_report_routes_batches_and_steps,
    test_model_info,
    test_reward_from_samples_equals_model,
    test_tracking_from_clip_qpos_and_obs,
    test_websocket_stream_json_and_msgpack,
)
from test_service_errors import (  # noqa: F401
    test_an_unparseable_json_body_is_400_and_a_schema_invalid_one_422_on_every_post_route,
    test_api_key_protects_every_route,
    test_bad_input_is_422_with_a_useful_message,
    test_health_needs_no_key_and_the_key_opens_the_rest,
    test_undecodable_bodies_are_refused_with_what_failed,
)
from test_service_rollout import (  # noqa: F401
    test_full_pool_answers_503_with_retry_after,
    test_rollout_in_msgpack_is_the_json_stream_as_messages,
    test_rollout_matches_the_same_loop_in_process,
    test_rollout_streams_the_requested_frames_and_a_summary,
    test_rrd_rollout_passes_rerun_verify,
)
from websockets.sync.client import connect

from service.testing import RunningServer


@pytest.fixture(scope="module", params=ENGINES)
def engine(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def server(engine, tiny_checkpoint, request) -> Iterator[RunningServer]:
    with serve_on(engine, default_settings(tiny_checkpoint), request, "default") as running:
        yield running


@pytest.fixture(scope="module")
def strict_server(engine, tiny_checkpoint, request) -> Iterator[RunningServer]:
    with serve_on(engine, strict_settings(tiny_checkpoint), request, "strict") as running:
        yield running


@pytest.fixture(scope="module")
def client(server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=30) as c:
        yield c


@pytest.fixture(scope="module")
def strict_client(strict_server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=strict_server.url, timeout=30, headers={"X-API-Key": API_KEY}) as c:
        yield c


def test_every_answer_names_its_replica(server, client, strict_server):
    named = {client.get(path).headers.get("x-bfm-replica") for path in ("/healthz", "/model", "/nowhere")}
    with httpx.Client(base_url=strict_server.url) as anonymous:
        named.add(anonymous.get("/model").headers.get("x-bfm-replica"))  # a 401 too
    with connect(server.url.replace("http", "ws") + "/act/stream") as ws:
        named.add(ws.response.headers.get("x-bfm-replica"))  # the WebSocket's handshake
    assert None not in named and all(name.rsplit(":", 1)[1].isdigit() for name in named)


def test_bfm_rollout_tasks_in_parallel(server, tmp_path, capsys):
    """More rollouts at once than the server's workers (2): the busy ones wait out their 503s; order is kept."""
    from bfm_client import cli

    tasks = [{"reward": "stand", "steps": 5 + i, "seed": i} for i in range(5)] + [{"goal": "nope", "steps": 3}]
    file = tmp_path / "tasks.json"
    file.write_text(json.dumps(tasks))
    assert cli.main(["rollout", "--tasks", str(file), "--parallel", "4", "--url", server.url, "--quiet"]) == 1
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["task"] for line in lines] == list(range(6))
    assert [line["steps"] for line in lines[:5]] == [5, 6, 7, 8, 9] and all(x["status"] == "done" for x in lines[:5])
    assert "422" in lines[5]["error"] and "nope" in lines[5]["error"]  # a bad task fails alone
