"""Queue times: the database's clock on PostgreSQL, this host's on SQLite; and the stored
strings of the status and outcome enums."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from store import queue, testing
from store.models import JobStatus, RunOutcome
from tests.service.fixtures import Backend

SKEW_S = 3600.0
SPEC: dict[str, Any] = {"scene": {"frames": 20}, "seed": 1}


@pytest.fixture
def skewed(monkeypatch: pytest.MonkeyPatch) -> Iterator[float]:
    """This process's clock an hour ahead (the test-only switch), for the test's duration."""
    monkeypatch.setenv(testing.CLOCK_SKEW_VARIABLE, str(SKEW_S))
    testing.clock_skew_s.cache_clear()
    yield SKEW_S
    monkeypatch.delenv(testing.CLOCK_SKEW_VARIABLE)
    testing.clock_skew_s.cache_clear()


def test_the_skew_switch_moves_this_process_clock(skewed: float) -> None:
    assert queue.now() - time.time() == pytest.approx(skewed, abs=5)


def test_a_bad_skew_names_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(testing.CLOCK_SKEW_VARIABLE, "soon")
    testing.clock_skew_s.cache_clear()
    try:
        with pytest.raises(ValueError, match="MOCAP_TEST_CLOCK_SKEW_S='soon'"):
            queue.now()
    finally:
        monkeypatch.delenv(testing.CLOCK_SKEW_VARIABLE)
        testing.clock_skew_s.cache_clear()


def test_lease_times_come_from_the_queue_clock(clean: Backend, skewed: float) -> None:
    """PostgreSQL: an hour's skew of this host changes no stored time, and nobody's lease
    looks expired to it. SQLite (one host): the times are this host's, skew included."""
    job_id, _ = queue.submit(clean.db, queue.NewJob(spec=SPEC, work_units=1), max_attempts=3)
    lease = queue.claim(clean.db, "w1", lease_s=30)
    assert lease is not None and lease.job_id == job_id
    ((created_at, started_at, expires_at),) = clean.rows(
        "SELECT created_at, started_at, lease_expires_at FROM jobs")
    ((run_started_at,),) = clean.rows("SELECT started_at FROM job_runs")
    expected = time.time() + (skewed if clean.db.is_sqlite else 0.0)
    for value in (created_at, started_at, run_started_at):
        assert value == pytest.approx(expected, abs=60)
    assert expires_at == pytest.approx(started_at + 30, abs=1)
    assert queue.requeue_expired(clean.db) == 0
    assert queue.touch(clean.db, lease, progress=0.5, lease_s=30) is False
    assert queue.complete(clean.db, lease, {"ok": True}, {})
    ((finished_at,),) = clean.rows("SELECT finished_at FROM jobs")
    assert finished_at == pytest.approx(expected, abs=60)


def test_the_enums_store_the_same_strings_as_before(clean: Backend) -> None:
    """No migration: the columns hold the enums' values, the strings they always held."""
    assert [s.value for s in JobStatus] == [
        "queued", "running", "succeeded", "failed", "cancelled"]
    assert [o.value for o in RunOutcome] == [
        "succeeded", "failed", "cancelled", "released", "crashed", "lost", "rejected"]
    ids = [queue.submit(clean.db, queue.NewJob(spec={**SPEC, "seed": i}, work_units=1),
                        max_attempts=3)[0] for i in range(3)]
    first = queue.claim(clean.db, "w1", lease_s=30)
    second = queue.claim(clean.db, "w1", lease_s=30)
    assert first is not None and second is not None
    assert queue.fail(clean.db, first, "boom")
    assert queue.release(clean.db, second)
    assert queue.cancel(clean.db, ids[2]) is JobStatus.CANCELLED
    assert clean.rows("SELECT id, status FROM jobs ORDER BY id") == [
        (ids[0], "failed"), (ids[1], "queued"), (ids[2], "cancelled")]
    assert clean.rows("SELECT job_id, outcome FROM job_runs ORDER BY job_id") == [
        (ids[0], "failed"), (ids[1], "released")]
