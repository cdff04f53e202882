"""Reading stored results back."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import sqlalchemy as sa

from engine.summary import RunSummary
from store.arrays import decode
from store.db import Database
from store.models import ARRAYS, RESULTS


def load_summary(db: Database, job_id: int) -> dict[str, Any] | None:
    """The stored summary of a succeeded job, or None."""
    with db.reading() as connection:
        summary = connection.execute(
            sa.select(RESULTS.c.summary).where(RESULTS.c.job_id == job_id)
        ).scalar_one_or_none()
    return None if summary is None else dict(summary)


def load_run_summary(db: Database, job_id: int) -> RunSummary | None:
    """The stored summary of a succeeded job as the engine's typed model (a summary stored
    before the model existed is read leniently: ``engine.summary``), or None."""
    summary = load_summary(db, job_id)
    return None if summary is None else RunSummary.model_validate(summary)


def load_served_summary(db: Database, job_id: int) -> dict[str, Any] | None:
    """The stored summary as the API serves it: ``RunSummary``'s JSON (a summary stored before
    the nested ``smoothed`` object comes back in the current form), or None."""
    summary = load_run_summary(db, job_id)
    return None if summary is None else summary.to_json()


def load_run_summaries(db: Database, job_ids: Iterable[int]) -> dict[int, RunSummary]:
    """Stored summaries by job id, typed (``load_run_summary``)."""
    return {
        job_id: RunSummary.model_validate(summary)
        for job_id, summary in load_summaries(db, job_ids).items()
    }


def load_summaries(db: Database, job_ids: Iterable[int]) -> dict[int, dict[str, Any]]:
    """Stored summaries by job id, as stored."""
    ids = list(job_ids)
    if not ids:
        return {}
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(RESULTS.c.job_id, RESULTS.c.summary)
            .where(RESULTS.c.job_id.in_(ids))
        ).all()
    return {int(job_id): dict(summary) for job_id, summary in rows}


def load_arrays(db: Database, job_id: int, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The named arrays of a stored result (missing names are left out)."""
    wanted = list(names)
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(ARRAYS.c.name, ARRAYS.c.encoding, ARRAYS.c.shape,
                      ARRAYS.c.data)
            .where(ARRAYS.c.job_id == job_id, ARRAYS.c.name.in_(wanted))
        ).all()
    return {name: decode(encoding, list(shape), bytes(data))
            for name, encoding, shape, data in rows}
