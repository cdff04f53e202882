"""The API killed (SIGKILL) right after answering 202: the job is committed and runs."""

from __future__ import annotations

import signal

import httpx

from tests.service.fixtures import TINY_JOB, Backend, Processes, job_status, wait_for


def test_a_202_survives_the_api_being_killed(clean: Backend, procs: Processes) -> None:
    url = procs.server(clean)
    server = procs.started[-1]
    response = httpx.post(url + "/jobs", json=TINY_JOB)
    assert response.status_code == 202
    server.send_signal(signal.SIGKILL)
    server.wait(10)
    job_id = response.json()["id"]
    assert job_status(clean, job_id) == "queued"
    procs.worker(clean)
    wait_for(lambda: job_status(clean, job_id) == "succeeded", 60)
    again = procs.server(clean)
    result = httpx.get(f"{again}/jobs/{job_id}/result")
    assert result.status_code == 200 and len(result.json()["markers"]) == 8
