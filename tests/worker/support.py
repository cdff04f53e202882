"""Helpers of the worker tests: submit straight into the queue, read runs, find a worker's
runner child."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from engine import RunSpec
from engine.run import work_units
from store import queue
from tests.service.fixtures import Backend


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
