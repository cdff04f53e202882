"""What /health reports."""

from __future__ import annotations

import sqlalchemy as sa

from store.db import Database
from store.models import JOBS, WORKERS
from store.queue import now


def check(db: Database) -> tuple[int, int, int] | None:
    """``(queued, running, workers seen in the last minute)``, or None if the database is
    unreachable."""
    try:
        with db.reading() as connection:
            counts: dict[str, int] = dict(connection.execute(
                sa.select(JOBS.c.status, sa.func.count())
                .where(JOBS.c.status.in_(("queued", "running")))
                .group_by(JOBS.c.status)
            ).tuples().all())
            workers = connection.execute(
                sa.select(sa.func.count()).select_from(WORKERS)
                .where(WORKERS.c.seen_at > now() - 60)
            ).scalar_one()
    except sa.exc.SQLAlchemyError:
        return None
    return int(counts.get("queued", 0)), int(counts.get("running", 0)), int(workers)
