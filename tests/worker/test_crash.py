"""A worker SIGKILLed mid-run: another worker re-runs the job; the stored result equals a
clean run's."""

from __future__ import annotations

import signal

from engine import RunSpec, run
from tests.service.fixtures import Backend, Processes, long_job, wait_for
from tests.worker.support import assert_stored_equals, job, runs, submit


def test_a_killed_workers_job_is_rerun_and_equals_a_clean_run(
    clean: Backend, procs: Processes
) -> None:
    body = long_job()
    job_id = submit(clean, body)
    first = procs.worker(clean)
    wait_for(lambda: job(clean, job_id)["progress"] >= 0.1, 120)
    first.send_signal(signal.SIGKILL)
    first.wait(10)
    assert job(clean, job_id)["status"] == "running"  # until its lease expires

    clean_run = run(RunSpec.model_validate(body))  # meanwhile
    procs.worker(clean)
    wait_for(lambda: job(clean, job_id)["status"] == "succeeded", 120)
    state = job(clean, job_id)
    assert state["attempts"] == 2 and state["error"] is None
    (_, a1, w1, o1), (_, a2, w2, o2) = runs(clean, job_id)
    assert (a1, o1, a2, o2) == (1, "lost", 2, "succeeded") and w1 != w2
    assert_stored_equals(clean, job_id, clean_run)
