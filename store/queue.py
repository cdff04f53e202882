"""The job queue, in the jobs table.

Guarantees (and how):

- A job is claimed by one statement: ``UPDATE jobs ... WHERE id = (SELECT id ... LIMIT 1
  [FOR UPDATE SKIP LOCKED]) RETURNING``, in ``BEGIN IMMEDIATE`` on SQLite. Never
  "read a queued job, then set it running", which double-claims under concurrency.
- A claim is a lease: ``lease_owner`` + ``claims`` (the claim counter) identify it,
  ``lease_expires_at`` bounds
  it; the worker renews it by heartbeat. Every later write of the run (progress, completion,
  failure, release) is guarded by ``id``, ``lease_owner``, ``claims`` and ``status='running'``,
  so a run whose lease was taken over can write nothing.
- An expired lease puts the job back in the queue (or fails it after ``max_attempts``).
- Lease times come from one clock: on PostgreSQL the database's (``now()``, see ``clock``), so
  hosts whose clocks disagree still agree on every lease; on SQLite (one host) this host's.
- Completion marks the job succeeded and inserts the result in one transaction; the results
  table's primary key is the job id, so a result is committed at most once.

Execution is at-least-once, not exactly-once: a run whose worker stalls past its lease
without dying may still be computing when the job's next attempt starts (it cannot commit).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from store.db import Database
from store.models import ARRAYS, BATCHES, JOBS, RESULTS, RUNS, WORKERS, JobStatus, RunOutcome
from store.testing import clock_skew_s


def now() -> float:
    """This host's clock, UTC epoch seconds (plus the test-only ``MOCAP_TEST_CLOCK_SKEW_S``).
    The queue's times come from ``clock``, which reads this one on SQLite only; elsewhere it
    dates what is not a queue time (when a write failed)."""
    return time.time() + clock_skew_s()


_DATABASE_NOW = sa.cast(sa.extract("epoch", sa.func.now()), sa.Float)


def _on_sqlite(on: Database | Connection) -> bool:
    return on.is_sqlite if isinstance(on, Database) else on.dialect.name == "sqlite"


def clock(on: Database | Connection) -> sa.ColumnElement[float]:
    """The queue's time, UTC epoch seconds, as an SQL expression for the queue's writes and
    lease comparisons. PostgreSQL: the database's clock, ``extract(epoch from now())`` (the
    transaction's start, so one transaction's times are equal): every host compares leases on
    the same clock and needs no NTP. SQLite serves one host: this host's clock (``now``)."""
    return sa.literal(now(), sa.Float) if _on_sqlite(on) else _DATABASE_NOW


def clock_value(connection: Connection) -> float:
    """``clock``'s value inside a transaction (for rows inserted many at once, whose values
    cannot be SQL expressions)."""
    if _on_sqlite(connection):
        return now()
    return float(connection.execute(sa.select(_DATABASE_NOW)).scalar_one())


EncodedArrays = dict[str, tuple[str, list[int], bytes]]
"""A result's arrays as stored: name -> ``(encoding, shape, data)`` (``store.arrays``)."""


class IdempotencyConflictError(Exception):
    """The Idempotency-Key was already used with a different body."""

    def __init__(self, job_id: int) -> None:
        super().__init__(f"Idempotency-Key already used for job {job_id} with another body")
        self.job_id = job_id


@dataclass(frozen=True)
class Lease:
    """A claimed job: the run's identity for every guarded write."""

    job_id: int
    claim: int
    attempt: int
    worker_id: str
    spec: dict[str, Any]


@dataclass(frozen=True)
class NewJob:
    """What a submission inserts."""

    spec: dict[str, Any]
    work_units: int
    name: str | None = None
    idempotency_key: str | None = None
    body_sha256: str | None = None
    batch_id: int | None = None
    sweep_point: int | None = None
    repeat: int | None = None


def _job_values(
    job: NewJob, max_attempts: int, at: float | sa.ColumnElement[float]
) -> dict[str, Any]:
    return {
        "name": job.name, "status": JobStatus.QUEUED, "spec": job.spec,
        "work_units": job.work_units,
        "batch_id": job.batch_id, "sweep_point": job.sweep_point, "repeat": job.repeat,
        "idempotency_key": job.idempotency_key, "body_sha256": job.body_sha256,
        "attempts": 0, "claims": 0, "max_attempts": max_attempts, "progress": 0.0,
        "cancel_requested": False, "created_at": at, "updated_at": at,
    }


def submit(db: Database, job: NewJob, *, max_attempts: int) -> tuple[int, bool]:
    """Insert a queued job and commit; ``(id, created)``. With an idempotency key already
    used for the same body, the existing job's id and ``created=False``."""
    if job.idempotency_key is not None:
        existing = _by_idempotency_key(db, job.idempotency_key)
        if existing is not None:
            return _replay(existing, job)
    try:
        with db.writing() as connection:
            job_id = connection.execute(
                sa.insert(JOBS).values(**_job_values(job, max_attempts, clock(db)))
                .returning(JOBS.c.id)
            ).scalar_one()
    except sa.exc.IntegrityError:
        if job.idempotency_key is None:
            raise
        existing = _by_idempotency_key(db, job.idempotency_key)
        if existing is None:
            raise
        return _replay(existing, job)
    return int(job_id), True


def _by_idempotency_key(db: Database, key: str) -> tuple[int, str | None] | None:
    with db.reading() as connection:
        row = connection.execute(
            sa.select(JOBS.c.id, JOBS.c.body_sha256).where(JOBS.c.idempotency_key == key)
        ).first()
    return None if row is None else (int(row[0]), row[1])


def _replay(existing: tuple[int, str | None], job: NewJob) -> tuple[int, bool]:
    job_id, sha = existing
    if sha != job.body_sha256:
        raise IdempotencyConflictError(job_id)
    return job_id, False


def submit_many(connection: Connection, jobs: Sequence[NewJob], *, max_attempts: int) -> None:
    """Insert queued jobs inside the caller's write transaction (a batch)."""
    at = clock_value(connection)
    connection.execute(sa.insert(JOBS), [_job_values(job, max_attempts, at) for job in jobs])


def cancel(db: Database, job_id: int) -> JobStatus | None:
    """Cancel a job: a queued one at once, a running one at its next frame (its worker sees
    ``cancel_requested``). The job's status afterwards, or None if there is no such job."""
    at = clock(db)
    with db.writing() as connection:
        status = connection.execute(
            sa.update(JOBS).where(JOBS.c.id == job_id, JOBS.c.status == JobStatus.QUEUED)
            .values(status=JobStatus.CANCELLED, cancel_requested=True, finished_at=at,
                    updated_at=at)
            .returning(JOBS.c.status)
        ).scalar_one_or_none()
        if status is not None:
            return JobStatus(status)
        connection.execute(
            sa.update(JOBS).where(JOBS.c.id == job_id, JOBS.c.status == JobStatus.RUNNING)
            .values(cancel_requested=True, updated_at=at)
        )
        current = connection.execute(sa.select(JOBS.c.status).where(JOBS.c.id == job_id)).scalar()
    return None if current is None else JobStatus(current)


@dataclass(frozen=True)
class BatchCancel:
    """What cancelling a batch did: queued jobs cancelled, running ones asked to stop."""

    cancelled: int
    stopping: int


def cancel_batch(db: Database, batch_id: int) -> BatchCancel | None:
    """Cancel every job of a batch the way ``cancel`` cancels one: every queued job at once
    (one statement), every running one at its next frame (``cancel_requested``). None if
    there is no such batch."""
    at = clock(db)
    with db.writing() as connection:
        if connection.execute(
            sa.select(BATCHES.c.id).where(BATCHES.c.id == batch_id)
        ).first() is None:
            return None
        cancelled = connection.execute(
            sa.update(JOBS).where(JOBS.c.batch_id == batch_id, JOBS.c.status == JobStatus.QUEUED)
            .values(status=JobStatus.CANCELLED, cancel_requested=True, finished_at=at,
                    updated_at=at)
        ).rowcount
        stopping = connection.execute(
            sa.update(JOBS).where(JOBS.c.batch_id == batch_id, JOBS.c.status == JobStatus.RUNNING)
            .values(cancel_requested=True, updated_at=at)
        ).rowcount
    return BatchCancel(cancelled=int(cancelled), stopping=int(stopping))


def requeue_expired(db: Database) -> int:
    """Put running jobs whose lease expired back in the queue; fail those out of attempts;
    cancel those whose cancellation was asked. Returns how many jobs were touched."""
    at = clock(db)
    expired = sa.and_(JOBS.c.status == JobStatus.RUNNING, JOBS.c.lease_expires_at < at)
    cleared = {"lease_owner": None, "lease_expires_at": None, "updated_at": at}
    touched: list[tuple[int, int]] = []
    with db.writing() as connection:
        for where, values in (
            (JOBS.c.cancel_requested, {"status": JobStatus.CANCELLED, "finished_at": at}),
            (JOBS.c.attempts >= JOBS.c.max_attempts, {
                "status": JobStatus.FAILED, "finished_at": at,
                "error": "the job's worker was lost (lease expired) on every attempt",
            }),
            (sa.true(), {"status": JobStatus.QUEUED, "progress": 0.0}),
        ):
            rows = connection.execute(
                sa.update(JOBS).where(expired, where).values(**values, **cleared)
                .returning(JOBS.c.id, JOBS.c.claims)
            ).all()
            touched.extend((int(r[0]), int(r[1])) for r in rows)
        for job_id, claim_number in touched:
            connection.execute(
                sa.update(RUNS)
                .where(RUNS.c.job_id == job_id, RUNS.c.claim == claim_number,
                       RUNS.c.outcome.is_(None))
                .values(outcome=RunOutcome.LOST)
            )
    return len(touched)


def claim(db: Database, worker_id: str, lease_s: float) -> Lease | None:
    """Atomically take the oldest queued job, with a lease, and record the run."""
    at = clock(db)
    oldest = (
        sa.select(JOBS.c.id).where(JOBS.c.status == JobStatus.QUEUED).order_by(JOBS.c.id).limit(1)
        .with_for_update(skip_locked=True).scalar_subquery()
    )
    with db.writing() as connection:
        row = connection.execute(
            sa.update(JOBS).where(JOBS.c.id == oldest, JOBS.c.status == JobStatus.QUEUED)
            .values(status=JobStatus.RUNNING, attempts=JOBS.c.attempts + 1,
                    claims=JOBS.c.claims + 1, lease_owner=worker_id,
                    lease_expires_at=at + lease_s, progress=0.0, updated_at=at,
                    started_at=sa.func.coalesce(JOBS.c.started_at, at))
            .returning(JOBS.c.id, JOBS.c.claims, JOBS.c.attempts, JOBS.c.spec)
        ).first()
        if row is None:
            return None
        lease = Lease(int(row[0]), int(row[1]), int(row[2]), worker_id, dict(row[3]))
        connection.execute(sa.insert(RUNS).values(
            job_id=lease.job_id, claim=lease.claim, attempt=lease.attempt, worker_id=worker_id,
            started_at=at, heartbeat_at=at,
        ))
    return lease


def _held(lease: Lease) -> sa.ColumnElement[bool]:
    return sa.and_(JOBS.c.id == lease.job_id, JOBS.c.lease_owner == lease.worker_id,
                   JOBS.c.claims == lease.claim, JOBS.c.status == JobStatus.RUNNING)


def _run_of(lease: Lease) -> sa.ColumnElement[bool]:
    return sa.and_(RUNS.c.job_id == lease.job_id, RUNS.c.claim == lease.claim)


def touch(
    db: Database, lease: Lease, *, progress: float | None, lease_s: float | None
) -> bool | None:
    """Write progress and/or renew the lease (``lease_s``). Returns whether cancellation was
    asked, or None when the lease is lost (the run must stop and write nothing more)."""
    at = clock(db)
    values: dict[str, Any] = {"updated_at": at}
    if progress is not None:
        values["progress"] = min(max(progress, 0.0), 1.0)
    if lease_s is not None:
        values["lease_expires_at"] = at + lease_s
    with db.writing() as connection:
        cancel_requested = connection.execute(
            sa.update(JOBS).where(_held(lease)).values(**values).returning(JOBS.c.cancel_requested)
        ).scalar_one_or_none()
        if cancel_requested is None:
            return None
        if lease_s is not None:
            connection.execute(sa.update(RUNS).where(_run_of(lease)).values(heartbeat_at=at))
    return bool(cancel_requested)


class _LeaseLostError(Exception):
    pass


def _finish(lease: Lease, connection: Connection, values: dict[str, Any]) -> None:
    at = clock(connection)
    done = connection.execute(
        sa.update(JOBS).where(_held(lease)).values(
            **values, lease_owner=None, lease_expires_at=None, updated_at=at
        )
    ).rowcount
    if done != 1:
        raise _LeaseLostError


def end_run(db: Database, lease: Lease, outcome: RunOutcome) -> None:
    """Record how the run ended (also when its writes were rejected), once."""
    with db.writing() as connection:
        connection.execute(
            sa.update(RUNS).where(_run_of(lease), RUNS.c.ended_at.is_(None))
            .values(ended_at=clock(db), outcome=outcome)
        )


def complete(
    db: Database,
    lease: Lease,
    summary: dict[str, Any],
    arrays: EncodedArrays,
) -> bool:
    """Mark the job succeeded and store its result, in one transaction. False (nothing
    written) when the lease is no longer this run's."""
    at = clock(db)
    try:
        with db.writing() as connection:
            _finish(lease, connection, {"status": JobStatus.SUCCEEDED, "progress": 1.0,
                                        "finished_at": at, "error": None})
            connection.execute(sa.insert(RESULTS).values(
                job_id=lease.job_id, attempt=lease.attempt, worker_id=lease.worker_id,
                summary=summary, created_at=at,
            ))
            if arrays:
                connection.execute(sa.insert(ARRAYS), [
                    {"job_id": lease.job_id, "name": name, "encoding": encoding,
                     "shape": shape, "data": data}
                    for name, (encoding, shape, data) in arrays.items()
                ])
            connection.execute(sa.update(RUNS).where(_run_of(lease))
                               .values(ended_at=at, outcome=RunOutcome.SUCCEEDED))
    except _LeaseLostError:
        end_run(db, lease, RunOutcome.REJECTED)
        return False
    return True


def _end(db: Database, lease: Lease, values: dict[str, Any], outcome: RunOutcome) -> bool:
    try:
        with db.writing() as connection:
            _finish(lease, connection, values)
            connection.execute(sa.update(RUNS).where(_run_of(lease))
                               .values(ended_at=clock(db), outcome=outcome))
    except _LeaseLostError:
        end_run(db, lease, RunOutcome.REJECTED)
        return False
    return True


def fail(db: Database, lease: Lease, message: str) -> bool:
    """Fail the job at once (a deterministic failure: retrying would fail the same way)."""
    return _end(db, lease, {"status": JobStatus.FAILED, "finished_at": clock(db),
                            "error": message},
                RunOutcome.FAILED)


def mark_cancelled(db: Database, lease: Lease) -> bool:
    """The run stopped because cancellation was asked."""
    return _end(db, lease, {"status": JobStatus.CANCELLED, "finished_at": clock(db)},
                RunOutcome.CANCELLED)


def release(db: Database, lease: Lease) -> bool:
    """Give the job back to the queue (worker draining); the attempt is not counted. A job
    whose cancellation was asked meanwhile is cancelled instead."""
    at = clock(db)
    values = {
        "status": sa.case((JOBS.c.cancel_requested, JobStatus.CANCELLED), else_=JobStatus.QUEUED),
        "attempts": JOBS.c.attempts - 1, "progress": 0.0,
        "finished_at": sa.case((JOBS.c.cancel_requested, at), else_=None),
    }
    return _end(db, lease, values, RunOutcome.RELEASED)


def retry_or_fail(db: Database, lease: Lease, message: str) -> bool:
    """A non-deterministic failure (the run's process died): queue the job again, or fail it
    when it has used its attempts."""
    at = clock(db)
    out_of_attempts = JOBS.c.attempts >= JOBS.c.max_attempts
    values = {
        "status": sa.case((JOBS.c.cancel_requested, JobStatus.CANCELLED),
                          (out_of_attempts, JobStatus.FAILED), else_=JobStatus.QUEUED),
        "error": sa.case((out_of_attempts, message), else_=None),
        "finished_at": sa.case((JOBS.c.cancel_requested, at), (out_of_attempts, at), else_=None),
        "progress": sa.case((out_of_attempts, JOBS.c.progress), else_=0.0),
    }
    return _end(db, lease, values, RunOutcome.CRASHED)


@dataclass(frozen=True)
class WriteError:
    """A database write that failed (what /health reports): who saw it, the message, when."""

    source: str
    message: str
    at: float


def worker_seen(
    db: Database, worker_id: str, hostname: str, pid: int, started_at: float,
    write_error: WriteError | None = None,
) -> None:
    """Record that a worker is alive (upsert), with its latest failed write, if any
    (None: its writes work)."""
    at = clock(db)
    values = {"seen_at": at, "write_error": None if write_error is None else write_error.message,
              "write_error_at": None if write_error is None else write_error.at}
    with db.writing() as connection:
        updated = connection.execute(
            sa.update(WORKERS).where(WORKERS.c.id == worker_id).values(**values)
        ).rowcount
        if not updated:
            connection.execute(sa.insert(WORKERS).values(
                id=worker_id, hostname=hostname, pid=pid, started_at=started_at, **values
            ))


def worker_gone(db: Database, worker_id: str) -> None:
    """A worker exited cleanly."""
    with db.writing() as connection:
        connection.execute(sa.delete(WORKERS).where(WORKERS.c.id == worker_id))
