"""Helpers of the worker tests: submit straight into the queue, read runs, find a worker's
runner child."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from engine import RunSpec
from engine.result import RunResult
from engine.run import work_units
from store import queue
from store.results import load_arrays, load_summary
from tests.service.fixtures import Backend

RUNTIME_KEYS = {"simulation_runtime_s", "filter_runtime_s", "runtime_s"}


def submit(backend: Backend, body: dict[str, Any], max_attempts: int = 3) -> int:
    """Validate like the API does and enqueue."""
    spec = RunSpec.model_validate(body)
    job_id, _ = queue.submit(backend.db, queue.NewJob(
        spec=spec.model_dump(mode="json"), work_units=work_units(spec)), max_attempts=max_attempts)
    return job_id


def job(backend: Backend, job_id: int) -> dict[str, Any]:
    """The job row as a dict."""
    with backend.db.reading() as connection:
        row = connection.exec_driver_sql(
            "SELECT status, attempts, claims, progress, error FROM jobs WHERE id = ?"
            if backend.db.is_sqlite else
            "SELECT status, attempts, claims, progress, error FROM jobs WHERE id = %s",
            (job_id,),
        ).one()
    return dict(zip(("status", "attempts", "claims", "progress", "error"), row, strict=True))


def runs(backend: Backend, job_id: int) -> list[tuple[Any, ...]]:
    """``(claim, attempt, worker_id, outcome)`` of each run of a job."""
    return [tuple(r) for r in backend.rows(
        "SELECT claim, attempt, worker_id, outcome FROM job_runs WHERE job_id = :j ORDER BY claim",
        j=job_id)]


def runner_pid(pid: int) -> int:
    """The engine child of worker ``pid`` (Linux /proc; not multiprocessing's tracker)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        for child in (int(p) for p in text.split()):
            command = Path(f"/proc/{child}/cmdline").read_bytes()
            if b"resource_tracker" not in command:
                found.append(child)
    (runner,) = found
    return runner


def assert_stored_equals(backend: Backend, job_id: int, clean_run: RunResult) -> None:
    """The job's stored summary (run times aside) and every array equal ``clean_run``'s (arrays
    as stored: float32)."""
    summary = load_summary(backend.db, job_id)
    assert summary is not None
    want = {k: v for k, v in clean_run.summary.items() if k not in RUNTIME_KEYS}
    assert {k: v for k, v in summary.items() if k not in RUNTIME_KEYS} == want
    stored = load_arrays(backend.db, job_id, clean_run.arrays)
    assert set(stored) == set(clean_run.arrays)
    for name, array in clean_run.arrays.items():
        expected = array.astype(np.float32) if array.dtype.kind == "f" else array
        np.testing.assert_array_equal(stored[name], expected, err_msg=name)
