"""Database errors while a worker records a run's end: a transient one is retried, a permanent
one fails the job with the reason."""

from __future__ import annotations

from typing import Any

import pytest
import sqlalchemy as sa

from store import queue
from store.settings import Settings
from tests.service.fixtures import TINY_JOB, Backend
from tests.worker.support import job, runs, submit
from worker import loop


def test_a_failed_commit_of_the_result_is_retried(
    clean: Backend, monkeypatch: pytest.MonkeyPatch
) -> None:
    job_id = submit(clean, TINY_JOB)
    real_complete = queue.complete
    calls: list[int] = []

    def flaky_complete(*args: Any, **kwargs: Any) -> bool:
        calls.append(1)
        if len(calls) < 3:  # the database refuses twice (locked / connection dropped)
            raise sa.exc.OperationalError("COMMIT", {}, Exception("database is locked"))
        return real_complete(*args, **kwargs)

    monkeypatch.setattr(loop.queue, "complete", flaky_complete)
    worker = loop.Worker(Settings(database_url=clean.url, lease_s=10.0), max_jobs=1)
    try:
        assert worker.serve() == 1
    finally:
        worker.runner.kill()
    assert len(calls) == 3
    state = job(clean, job_id)
    assert state["status"] == "succeeded" and state["attempts"] == 1
    assert [r[3] for r in runs(clean, job_id)] == ["succeeded"]


def test_a_result_the_database_always_refuses_fails_the_job_with_the_reason(
    clean: Backend, monkeypatch: pytest.MonkeyPatch
) -> None:
    job_id = submit(clean, TINY_JOB)
    calls: list[int] = []

    def refused(*_args: Any, **_kwargs: Any) -> bool:
        calls.append(1)  # not transient: retrying the same write cannot help
        raise sa.exc.DataError("INSERT", {}, Exception("value out of range for type integer"))

    monkeypatch.setattr(loop.queue, "complete", refused)
    worker = loop.Worker(Settings(database_url=clean.url, lease_s=10.0), max_jobs=1)
    try:
        assert worker.serve() == 1
    finally:
        worker.runner.kill()
    assert len(calls) == 1
    state = job(clean, job_id)
    assert state["status"] == "failed" and state["attempts"] == 1
    assert state["error"] == ("the run's end could not be stored: "
                              "value out of range for type integer")
    assert [r[3] for r in runs(clean, job_id)] == ["failed"]
