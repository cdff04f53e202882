"""A database error while a worker records a run's end is retried, not fatal."""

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
