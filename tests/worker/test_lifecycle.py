"""Cancellation, SIGTERM drain, deterministic failures, time limits, a dying engine process."""

from __future__ import annotations

import os
import signal

from store import queue
from tests.service.fixtures import TINY_JOB, Backend, Processes, long_job, wait_for
from tests.worker.support import job, runner_pid, runs, submit

ENDLESS = long_job(frames=20_000, particles=2000)


def _running(backend: Backend, job_id: int, progress: float = 0.02) -> None:
    wait_for(lambda: (j := job(backend, job_id))["status"] == "running"
             and j["progress"] >= progress, 120)


def test_cancel_a_running_job_stops_it_at_its_next_frame(clean: Backend, procs: Processes) -> None:
    job_id = submit(clean, ENDLESS)
    procs.worker(clean)
    _running(clean, job_id)
    assert queue.cancel(clean.db, job_id) == "running"
    wait_for(lambda: job(clean, job_id)["status"] == "cancelled", 30)
    assert job(clean, job_id)["progress"] < 1
    assert [r[3] for r in runs(clean, job_id)] == ["cancelled"]
    after = submit(clean, TINY_JOB)  # the worker goes on
    wait_for(lambda: job(clean, after)["status"] == "succeeded", 60)


def test_sigterm_releases_the_job_and_exits(clean: Backend, procs: Processes) -> None:
    job_id = submit(clean, ENDLESS)
    worker = procs.worker(clean)
    _running(clean, job_id)
    worker.send_signal(signal.SIGTERM)
    assert worker.wait(60) == 0
    state = job(clean, job_id)
    assert (state["status"], state["attempts"], state["claims"]) == ("queued", 0, 1)
    assert [r[3] for r in runs(clean, job_id)] == ["released"]
    assert clean.rows("SELECT count(*) FROM workers") == [(0,)]


def test_sigterm_finishes_a_job_that_is_almost_done(clean: Backend, procs: Processes) -> None:
    job_id = submit(clean, long_job())
    worker = procs.worker(clean, MOCAP_DRAIN_FINISH_FRACTION="0.1")
    _running(clean, job_id, progress=0.15)
    worker.send_signal(signal.SIGTERM)
    assert worker.wait(120) == 0
    assert job(clean, job_id)["status"] == "succeeded"


def test_a_deterministic_failure_fails_at_once(clean: Backend, procs: Processes) -> None:
    bad = {**TINY_JOB, "filter": {"particles": 200, "prior_mean_m": [[0.0, 0.0]]}}  # 1 of 8
    job_id = submit(clean, bad)
    procs.worker(clean)
    wait_for(lambda: job(clean, job_id)["status"] == "failed", 60)
    state = job(clean, job_id)
    assert state["attempts"] == 1 and "filter.prior_mean_m" in state["error"]
    assert [r[3] for r in runs(clean, job_id)] == ["failed"]


def test_a_run_over_the_time_limit_is_killed_and_failed(clean: Backend, procs: Processes) -> None:
    job_id = submit(clean, ENDLESS)
    procs.worker(clean, MOCAP_JOB_TIMEOUT_S="1.5")
    wait_for(lambda: job(clean, job_id)["status"] == "failed", 60)
    assert "time limit" in job(clean, job_id)["error"]
    after = submit(clean, TINY_JOB)  # a fresh engine process takes the next job
    wait_for(lambda: job(clean, after)["status"] == "succeeded", 60)


def test_a_dead_engine_process_is_retried(clean: Backend, procs: Processes) -> None:
    job_id = submit(clean, long_job())
    worker = procs.worker(clean)
    _running(clean, job_id)
    os.kill(runner_pid(worker.pid), signal.SIGKILL)
    wait_for(lambda: job(clean, job_id)["status"] == "succeeded", 120)
    assert job(clean, job_id)["attempts"] == 2
    assert [r[3] for r in runs(clean, job_id)] == ["crashed", "succeeded"]
