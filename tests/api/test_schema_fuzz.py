"""Property-based fuzzing of every operation against the OpenAPI schema (schemathesis):
no 5xx, and every response (problem+json included) matches the documented schema."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import hypothesis
import pytest
import schemathesis
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.service.fixtures import TINY_JOB, Backend, Processes


@pytest.fixture(scope="module")
def fuzz_server(backend: Backend, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    processes = Processes(logs=tmp_path_factory.mktemp("fuzz"))
    # Small limits so fuzzed jobs stay cheap; no worker: jobs just queue.
    url = processes.server(backend, MOCAP_MAX_WORK_UNITS="2000000",
                           MOCAP_MAX_BATCH_JOBS="50")
    job = httpx.post(url + "/jobs", json=TINY_JOB).json()["id"]  # something to read
    assert job >= 1
    yield url
    processes.stop_all()


@pytest.fixture(scope="module")
def api_schema(fuzz_server: str) -> schemathesis.schemas.BaseSchema:
    return schemathesis.openapi.from_url(fuzz_server + "/openapi.json")


CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_schema_conformance]


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
                         ids=["positive", "negative"])
def test_no_server_errors_and_responses_match_the_schema(
    api_schema: schemathesis.schemas.BaseSchema, fuzz_server: str, mode: GenerationMode
) -> None:
    """Cases drawn across every operation of the live server's /openapi.json."""
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 12

    @hypothesis.given(case=api_schema.as_strategy(mode))
    @hypothesis.settings(max_examples=300, deadline=None, database=None,
                         suppress_health_check=list(hypothesis.HealthCheck))
    def check(case: schemathesis.Case) -> None:
        case.call_and_validate(base_url=fuzz_server, checks=CHECKS)

    check()
