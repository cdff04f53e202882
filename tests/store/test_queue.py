"""The queue on SQLite and PostgreSQL: atomic claims, leases, guarded completion, requeue,
cancellation, idempotent submission."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from store import queue
from store.arrays import encode_all
from store.db import Database
from store.migrate import upgrade
from store.results import load_arrays, load_summary
from tests.service.fixtures import Backend

SPEC: dict[str, Any] = {"scene": {"frames": 20}, "seed": 1}


def _submit(backend: Backend, n: int = 1, **kwargs: Any) -> list[int]:
    return [queue.submit(backend.db, queue.NewJob(spec={**SPEC, "seed": i}, work_units=1,
                                                  **kwargs), max_attempts=3)[0]
            for i in range(n)]


def _expire(backend: Backend, job_id: int) -> None:
    with backend.db.writing() as connection:
        connection.exec_driver_sql(
            f"UPDATE jobs SET lease_expires_at = 0 WHERE id = {int(job_id)}")


def test_migrations_are_idempotent(clean: Backend) -> None:
    upgrade(clean.db)
    assert clean.rows("SELECT version_num FROM alembic_version") == [("0003",)]


def test_submit_claim_complete(clean: Backend) -> None:
    (job_id,) = _submit(clean)
    lease = queue.claim(clean.db, "w1", lease_s=30)
    assert lease is not None and lease.job_id == job_id and lease.attempt == 1
    assert lease.spec == {**SPEC, "seed": 0}
    assert queue.claim(clean.db, "w2", lease_s=30) is None
    assert queue.touch(clean.db, lease, progress=0.5, lease_s=30) is False
    arrays = {"errors_mm": np.array([[1.0, np.nan]]), "visible": np.array([[[True, False]]])}
    assert queue.complete(clean.db, lease, {"ok": True}, encode_all(arrays))
    assert clean.rows("SELECT status, attempts, progress FROM jobs") == [("succeeded", 1, 1.0)]
    assert clean.rows("SELECT outcome FROM job_runs") == [("succeeded",)]
    assert load_summary(clean.db, job_id) == {"ok": True}
    back = load_arrays(clean.db, job_id, ["errors_mm", "visible", "absent"])
    assert set(back) == {"errors_mm", "visible"}
    np.testing.assert_array_equal(back["errors_mm"], arrays["errors_mm"].astype(np.float32))
    np.testing.assert_array_equal(back["visible"], arrays["visible"])


def test_concurrent_claims_never_take_one_job_twice(clean: Backend) -> None:
    jobs = set(_submit(clean, 40))
    claimed: list[int] = []
    lock = threading.Lock()

    def claimer(name: str) -> None:
        db = Database(clean.url)
        try:
            while (lease := queue.claim(db, name, lease_s=30)) is not None:
                with lock:
                    claimed.append(lease.job_id)
        finally:
            db.dispose()

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(claimed) == sorted(jobs)
    assert clean.rows("SELECT count(*) FROM job_runs") == [(40,)]


def test_completion_is_guarded_by_lease_owner_and_claim(clean: Backend) -> None:
    (job_id,) = _submit(clean)
    first = queue.claim(clean.db, "w1", lease_s=30)
    assert first is not None
    _expire(clean, job_id)
    assert queue.requeue_expired(clean.db) == 1
    second = queue.claim(clean.db, "w2", lease_s=30)
    assert second is not None and second.attempt == 2
    assert queue.touch(clean.db, first, progress=0.9, lease_s=30) is None  # lease lost
    assert not queue.complete(clean.db, first, {"by": "w1"}, {})
    assert not queue.fail(clean.db, first, "stale")
    assert queue.complete(clean.db, second, {"by": "w2"}, {})
    assert not queue.complete(clean.db, second, {"by": "w2 again"}, {})
    assert load_summary(clean.db, job_id) == {"by": "w2"}
    assert clean.rows("SELECT count(*) FROM results") == [(1,)]
    outcomes = clean.rows("SELECT claim, outcome FROM job_runs ORDER BY claim")
    assert outcomes == [(1, "rejected"), (2, "succeeded")]


def test_expired_leases_requeue_then_fail_after_max_attempts(clean: Backend) -> None:
    (job_id,) = [queue.submit(clean.db, queue.NewJob(spec=SPEC, work_units=1),
                              max_attempts=2)[0]]
    for attempt in (1, 2):
        lease = queue.claim(clean.db, f"w{attempt}", lease_s=30)
        assert lease is not None and lease.attempt == attempt
        assert queue.requeue_expired(clean.db) == 0  # not expired yet
        _expire(clean, job_id)
        assert queue.requeue_expired(clean.db) == 1
    status, attempts, error = clean.rows("SELECT status, attempts, error FROM jobs")[0]
    assert (status, attempts) == ("failed", 2)
    assert "lost" in error
    assert [r[0] for r in clean.rows("SELECT outcome FROM job_runs")] == ["lost", "lost"]


def test_cancel_queued_at_once_and_running_at_next_check(clean: Backend) -> None:
    queued, running, lost = _submit(clean, 3)
    lease = queue.claim(clean.db, "w1", lease_s=30)
    assert lease is not None and lease.job_id == queued
    assert queue.cancel(clean.db, running) == "cancelled"
    assert queue.cancel(clean.db, queued) == "running"
    assert queue.touch(clean.db, lease, progress=0.1, lease_s=30) is True
    assert queue.mark_cancelled(clean.db, lease)
    assert queue.cancel(clean.db, 999) is None
    # A cancelled job whose worker died is cancelled, not re-run.
    lease3 = queue.claim(clean.db, "w2", lease_s=30)
    assert lease3 is not None and lease3.job_id == lost
    queue.cancel(clean.db, lost)
    _expire(clean, lost)
    queue.requeue_expired(clean.db)
    assert [r[0] for r in clean.rows("SELECT status FROM jobs ORDER BY id")] == [
        "cancelled", "cancelled", "cancelled"]


def test_release_gives_the_job_back_without_counting_an_attempt(clean: Backend) -> None:
    _submit(clean)
    lease = queue.claim(clean.db, "w1", lease_s=30)
    assert lease is not None
    assert queue.release(clean.db, lease)
    assert clean.rows("SELECT status, attempts, claims FROM jobs") == [("queued", 0, 1)]
    again = queue.claim(clean.db, "w2", lease_s=30)
    assert again is not None and (again.attempt, again.claim) == (1, 2)
    assert not queue.complete(clean.db, lease, {}, {})
    assert queue.complete(clean.db, again, {}, {})


def test_crashed_runs_retry_until_max_attempts(clean: Backend) -> None:
    queue.submit(clean.db, queue.NewJob(spec=SPEC, work_units=1), max_attempts=2)
    for _ in range(2):
        lease = queue.claim(clean.db, "w", lease_s=30)
        assert lease is not None
        assert queue.retry_or_fail(clean.db, lease, "process died")
    assert clean.rows("SELECT status, attempts, error FROM jobs") == [
        ("failed", 2, "process died")]


def test_idempotent_submission(clean: Backend) -> None:
    job = queue.NewJob(spec=SPEC, work_units=1, idempotency_key="k1", body_sha256="a" * 64)
    ids: list[int] = []

    def submit() -> None:
        db = Database(clean.url)
        ids.append(queue.submit(db, job, max_attempts=3)[0])
        db.dispose()

    threads = [threading.Thread(target=submit) for _ in range(5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(set(ids)) == 1
    assert clean.rows("SELECT count(*) FROM jobs") == [(1,)]
    other = queue.NewJob(spec=SPEC, work_units=1, idempotency_key="k1", body_sha256="b" * 64)
    with pytest.raises(queue.IdempotencyConflictError):
        queue.submit(clean.db, other, max_attempts=3)


def test_large_result_round_trip(clean: Backend) -> None:
    """50 markers x 10 000 frames: one compact row per array."""
    (job_id,) = _submit(clean)
    lease = queue.claim(clean.db, "w", lease_s=30)
    assert lease is not None
    rng = np.random.default_rng(1)
    errors = rng.random((10_000, 50)) * 100
    errors[::7, 3] = np.nan
    visible = rng.random((10_000, 50, 5)) < 0.8
    assert queue.complete(clean.db, lease, {}, encode_all(
        {"errors_mm": errors, "visible": visible}))
    assert clean.rows("SELECT count(*) FROM result_arrays") == [(2,)]
    back = load_arrays(clean.db, job_id, ["errors_mm", "visible"])
    np.testing.assert_array_equal(back["errors_mm"], errors.astype(np.float32))
    np.testing.assert_array_equal(back["visible"], visible)
