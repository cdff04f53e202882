"""What /health reports."""

from __future__ import annotations

import sqlalchemy as sa

from store.db import Database
from store.models import Job, Worker
from store.queue import now


def check(db: Database) -> tuple[int, int, int] | None:
    """``(queued, running, workers seen in the last minute)``, or None if the database is
    unreachable."""
    try:
        with db.reading() as connection:
            counts = dict(connection.execute(
                sa.select(Job.status, sa.func.count())
                .where(Job.status.in_(("queued", "running")))  # type: ignore[attr-defined]
                .group_by(Job.status)
            ).all())
            workers = connection.execute(
                sa.select(sa.func.count()).select_from(Worker)
                .where(Worker.seen_at > now() - 60)  # type: ignore[arg-type]
            ).scalar_one()
    except sa.exc.SQLAlchemyError:
        return None
    return int(counts.get("queued", 0)), int(counts.get("running", 0)), int(workers)
