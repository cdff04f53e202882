"""Bearer tokens, the body size limit and the work budget (servers with their own settings)."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.service.fixtures import TINY_JOB, Backend, Processes

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def limited_servers(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[Processes, dict[str, str]]]:
    """Servers with small limits and a write token, one per backend, for this module."""
    processes = Processes(logs=tmp_path_factory.mktemp("limited"))
    yield processes, {}
    processes.stop_all()


@pytest.fixture
def limited(
    clean: Backend, limited_servers: tuple[Processes, dict[str, str]]
) -> Iterator[httpx.Client]:
    processes, urls = limited_servers
    if clean.name not in urls:
        urls[clean.name] = processes.server(
            clean, MOCAP_API_TOKEN="write-secret", MOCAP_MAX_BODY_BYTES="20000",
            MOCAP_MAX_WORK_UNITS="500000", MOCAP_MAX_BATCH_JOBS="10")
    with httpx.Client(base_url=urls[clean.name], timeout=30) as client:
        yield client


def test_writes_need_the_token_reads_stay_open(limited: httpx.Client) -> None:
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic eDp5"}):
        response = limited.post("/jobs", json=TINY_JOB, headers=headers)
        assert response.status_code == 401
        assert response.headers["content-type"].startswith(PROBLEM)
        assert response.headers["www-authenticate"] == "Bearer"
    assert limited.post("/jobs/1/cancel").status_code == 401
    assert limited.post("/batches", json={"base": TINY_JOB}).status_code == 401
    ok = limited.post("/jobs", json=TINY_JOB, headers={"Authorization": "Bearer write-secret"})
    assert ok.status_code == 202
    assert limited.get(f"/jobs/{ok.json()['id']}").status_code == 200
    assert limited.get("/jobs").status_code == 200


def test_huge_body_is_413(limited: httpx.Client) -> None:
    auth = {"Authorization": "Bearer write-secret"}
    huge = {**TINY_JOB, "name": "x" * 100, "radii_mm": [100.0] * 5000}
    response = limited.post("/jobs", json=huge, headers=auth)
    assert response.status_code == 413
    assert response.headers["content-type"].startswith(PROBLEM)
    assert "20000" in response.json()["detail"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted while streaming
        yield b'{"scene": {"preset": "seed-cube"}, "name": "'
        for _ in range(100):
            yield b"y" * 1000
        yield b'"}'

    streamed = limited.post("/jobs", content=chunks(),
                            headers={**auth, "content-type": "application/json"})
    assert streamed.status_code == 413


def test_jobs_over_the_work_budget_are_413_naming_the_field(limited: httpx.Client) -> None:
    auth = {"Authorization": "Bearer write-secret"}
    big = {**TINY_JOB, "filter": {"particles": 1000}}  # 1000 x 8 x 5 x 20 + ... > 500 000
    response = limited.post("/jobs", json=big, headers=auth)
    assert response.status_code == 413
    problem = response.json()
    assert problem["errors"][0]["field"] == "filter.particles"
    assert problem["errors"][0]["rule"] == "work_budget"
    assert "500000" in problem["detail"]
    batch = limited.post("/batches", headers=auth, json={
        "base": TINY_JOB, "sweep": {"filter.particles": [100, 1000]}})
    assert batch.status_code == 413
    assert batch.json()["errors"][0]["field"] == "sweep.filter.particles[1]"
    too_many = limited.post("/batches", headers=auth, json={"base": TINY_JOB, "repeats": 11})
    assert too_many.status_code == 413
    assert limited.get("/jobs").json()["items"] == []


def test_read_token_closes_reads(clean: Backend, procs: Processes) -> None:
    url = procs.server(clean, MOCAP_API_TOKEN="w", MOCAP_READ_TOKEN="r")
    with httpx.Client(base_url=url) as client:
        assert client.get("/jobs").status_code == 401
        assert client.get("/jobs/1", headers={"Authorization": "Bearer nope"}).status_code == 401
        assert client.get("/jobs", headers={"Authorization": "Bearer r"}).status_code == 200
        assert client.get("/jobs", headers={"Authorization": "Bearer w"}).status_code == 200
        assert client.get("/presets").status_code == 401
        assert client.post("/jobs", json=TINY_JOB,
                           headers={"Authorization": "Bearer r"}).status_code == 401
        assert client.get("/health").status_code == 200
