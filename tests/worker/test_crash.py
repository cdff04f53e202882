"""A worker SIGKILLed mid-run: another worker re-runs the job; the stored result equals a
clean run's."""

from __future__ import annotations

import signal

import numpy as np

from engine import RunSpec, run
from store.results import load_arrays, load_summary
from tests.service.fixtures import Backend, Processes, long_job, wait_for
from tests.worker.support import job, runs, submit

RUNTIME_KEYS = {"simulation_runtime_s", "filter_runtime_s", "runtime_s"}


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

    summary = load_summary(clean.db, job_id)
    assert summary is not None
    want = {k: v for k, v in clean_run.summary.items() if k not in RUNTIME_KEYS}
    assert {k: v for k, v in summary.items() if k not in RUNTIME_KEYS} == want
    stored = load_arrays(clean.db, job_id, clean_run.arrays)
    assert set(stored) == set(clean_run.arrays)
    for name, array in clean_run.arrays.items():
        expected = array.astype(np.float32) if array.dtype.kind == "f" else array
        np.testing.assert_array_equal(stored[name], expected, err_msg=name)
