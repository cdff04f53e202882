"""What /health reports: whether the database answers, whether it takes writes (a probe write
of the API, and the write errors workers reported), queue depth, live workers."""

from __future__ import annotations

from dataclasses import dataclass

import sqlalchemy as sa

from store.db import Database, error_message
from store.models import JOBS, WORKERS, WRITE_PROBES, JobStatus
from store.queue import WriteError, clock, now

LIVE_WORKER_S = 60.0
"""A worker counts as live (and its write error as current) when seen this recently."""


@dataclass(frozen=True)
class HealthState:
    """What the database said."""

    queued: int
    running: int
    workers: int
    probe_error: WriteError | None
    """Why the probe write failed (source ``api``), None when it committed."""
    worker_errors: list[WriteError]
    """Live workers' latest failed writes (source: the worker id)."""

    @property
    def write_errors(self) -> list[WriteError]:
        """Every current write error, the probe's first; empty when writes work."""
        return ([] if self.probe_error is None else [self.probe_error]) + self.worker_errors


def probe_write(db: Database, source: str) -> WriteError | None:
    """Commit a one-row write (``write_probes``); the error if the database refused it. An
    UPDATE that changes a row, so that SQLite must append a page (a full disk or a read-only
    file fails it) and PostgreSQL must write its WAL."""
    at = now()
    try:
        with db.writing() as connection:
            updated = connection.execute(
                sa.update(WRITE_PROBES).where(WRITE_PROBES.c.source == source)
                .values(written_at=clock(db))
            ).rowcount
            if not updated:
                connection.execute(sa.insert(WRITE_PROBES).values(source=source,
                                                                  written_at=clock(db)))
    except sa.exc.SQLAlchemyError as error:
        return WriteError("api", error_message(error), at)
    return None


def check(db: Database, probe_source: str) -> HealthState | None:
    """The service's state, or None if the database cannot be read."""
    try:
        with db.reading() as connection:
            counts: dict[str, int] = dict(connection.execute(
                sa.select(JOBS.c.status, sa.func.count())
                .where(JOBS.c.status.in_((JobStatus.QUEUED, JobStatus.RUNNING)))
                .group_by(JOBS.c.status)
            ).tuples().all())
            live = WORKERS.c.seen_at > clock(db) - LIVE_WORKER_S
            workers = connection.execute(
                sa.select(sa.func.count()).select_from(WORKERS).where(live)
            ).scalar_one()
            reported = connection.execute(
                sa.select(WORKERS.c.id, WORKERS.c.write_error, WORKERS.c.write_error_at)
                .where(live, WORKERS.c.write_error.is_not(None)).order_by(WORKERS.c.id)
            ).all()
    except sa.exc.SQLAlchemyError:
        return None
    return HealthState(int(counts.get(JobStatus.QUEUED, 0)), int(counts.get(JobStatus.RUNNING, 0)),
                       int(workers), probe_write(db, probe_source),
                       [WriteError(str(source), str(message), float(at or 0.0))
                        for source, message, at in reported])
