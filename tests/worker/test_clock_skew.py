"""Workers whose host clocks disagree (by an hour either way) respect each other's leases on
PostgreSQL: lease times come from the database's clock, not the hosts'.

With the hosts' clocks, the worker an hour ahead would see the lease of the worker an hour
behind as expired long ago (written at its "now" + lease) and put its running job back in the
queue at its first housekeeping; the job would then be claimed a second time."""

from __future__ import annotations

from typing import Any

import pytest

from store import queue
from tests.service.fixtures import TINY_JOB, Backend, Processes, long_job, wait_for
from tests.worker.support import job, runs, submit

SKEW_S = 3600.0
NEAR_S = 600.0
"""A stored time counts as the database's when it is this close to the database's clock (the
skews are six times larger)."""


def _seen_at(backend: Backend, pid: int) -> float | None:
    rows = backend.rows("SELECT seen_at FROM workers WHERE pid = :p", p=pid)
    return float(rows[0][0]) if rows else None


def _database_now(backend: Backend) -> float:
    return float(backend.rows("SELECT extract(epoch FROM now())")[0][0])


def _times_far_from_the_database_clock(backend: Backend) -> list[tuple[str, Any]]:
    now = _database_now(backend)
    found = []
    for table, columns in (
        ("jobs", ("created_at", "started_at", "finished_at", "updated_at", "lease_expires_at")),
        ("job_runs", ("started_at", "heartbeat_at", "ended_at")),
        ("workers", ("seen_at",)),
    ):
        for column in columns:
            for (value,) in backend.rows(f"SELECT {column} FROM {table}"):
                if value is not None and abs(float(value) - now) > NEAR_S:
                    found.append((f"{table}.{column}", float(value) - now))
    return found


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_workers_an_hour_apart_respect_each_others_leases(
    clean: Backend, procs: Processes
) -> None:
    held = submit(clean, long_job(frames=20_000))  # runs far longer than the checks below
    behind = procs.worker(clean, MOCAP_TEST_CLOCK_SKEW_S=str(-SKEW_S))
    wait_for(lambda: job(clean, held)["progress"] > 0, 180)
    ahead = procs.worker(clean, MOCAP_TEST_CLOCK_SKEW_S=str(SKEW_S))
    # Two housekeeping rounds of the worker ahead (each: its row, then requeue_expired), and
    # more than a lease (3 s) of renewals by the worker behind.
    first = wait_for(lambda: _seen_at(clean, ahead.pid), 180)
    wait_for(lambda: (_seen_at(clean, ahead.pid) or 0.0) > first, 60)
    second = _seen_at(clean, ahead.pid)
    assert second is not None
    wait_for(lambda: (_seen_at(clean, ahead.pid) or 0.0) > second, 60)

    state = job(clean, held)
    assert state["claims"] == 1, "the worker ahead put the running job back in the queue"
    assert state["status"] == "running", "the long job must still run during the checks"
    assert not _times_far_from_the_database_clock(clean)

    assert queue.cancel(clean.db, held) == "running"
    wait_for(lambda: job(clean, held)["status"] == "cancelled", 120)
    ((claim, attempt, worker_id, outcome),) = runs(clean, held)
    assert (claim, attempt, outcome) == (1, 1, "cancelled")
    assert worker_id.split(":")[1] == str(behind.pid)

    # Both workers now claim, renew and finish jobs on the database's clock.
    small = [submit(clean, {**TINY_JOB, "seed": seed}) for seed in range(6)]
    wait_for(lambda: all(job(clean, j)["status"] == "succeeded" for j in small), 180)
    assert all((job(clean, j)["claims"], job(clean, j)["attempts"]) == (1, 1) for j in small)
    assert not _times_far_from_the_database_clock(clean)
    assert behind.poll() is None and ahead.poll() is None
