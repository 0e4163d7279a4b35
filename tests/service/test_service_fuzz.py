"""Schemathesis over the OpenAPI schema: generated (valid and invalid) requests never get a 5xx or break the schema."""

from __future__ import annotations

import itertools

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.routers import rollout

EXAMPLES_PER_OPERATION = 25
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def api_schema(server):
    return schemathesis.openapi.from_url(f"{server.url}/openapi.json")


def _operations(api_schema):
    return [result.ok() for result in api_schema.get_all_operations()]


def test_fuzz_finds_no_server_error_and_no_schema_violation(api_schema, server, monkeypatch):
    # Generated rollouts may ask for up to max_steps (300) steps each: keep the default short for the fuzz.
    monkeypatch.setattr(rollout, "DEFAULT_STEPS", 5)
    operations = _operations(api_schema)
    assert {op.path for op in operations} >= {
        "/act",
        "/value",
        "/infer/reward",
        "/infer/goal",
        "/infer/tracking",
        "/rollout",
    }
    failures = []
    for operation, mode in itertools.product(operations, GenerationMode):
        if mode is GenerationMode.NEGATIVE and operation.method.upper() == "GET":
            continue  # no input to make invalid

        @given(case=operation.as_strategy(generation_mode=mode))
        @settings(
            max_examples=EXAMPLES_PER_OPERATION,
            deadline=None,
            database=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
        )
        def check(case):
            response = case.call(base_url=server.url, timeout=30)
            case.validate_response(response, checks=CHECKS)

        try:
            check()
        except Exception as error:  # noqa: BLE001 (collect every operation's failure, not only the first)
            failures.append(f"{operation.label} ({mode}): {error}")
    assert not failures, "\n\n".join(failures)
