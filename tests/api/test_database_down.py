"""With the database unreachable: /health says so (503) and requests get a 503 problem."""

from __future__ import annotations

import time

import httpx

from tests.service.fixtures import TINY_JOB, Backend, Processes, free_port


def test_unreachable_database_is_503_not_500(procs: Processes) -> None:
    nowhere = Backend("postgresql", "postgresql+psycopg://nobody@127.0.0.1:1/none", None)  # type: ignore[arg-type]
    port = free_port()
    procs.spawn(["-m", "api", "--port", str(port), "--log-level", "warning"],
                {"MOCAP_DATABASE_URL": nowhere.url})
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            health = httpx.get(url + "/health", timeout=10)
            break
        except httpx.HTTPError:
            assert time.monotonic() < deadline, "the API did not start"
            time.sleep(0.2)
    assert health.status_code == 503
    assert health.json()["database"] is False
    for response in (httpx.get(url + "/jobs/1", timeout=10),
                     httpx.post(url + "/jobs", json=TINY_JOB, timeout=10)):
        assert response.status_code == 503
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.headers["retry-after"] == "5"
