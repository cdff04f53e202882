"""Reading stored results back."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import sqlalchemy as sa

from store.arrays import decode
from store.db import Database
from store.models import Result, ResultArray


def load_summary(db: Database, job_id: int) -> dict[str, Any] | None:
    """The stored summary of a succeeded job, or None."""
    with db.reading() as connection:
        summary = connection.execute(
            sa.select(Result.summary).where(Result.job_id == job_id)  # type: ignore[arg-type]
        ).scalar_one_or_none()
    return None if summary is None else dict(summary)


def load_summaries(db: Database, job_ids: Iterable[int]) -> dict[int, dict[str, Any]]:
    """Stored summaries by job id."""
    ids = list(job_ids)
    if not ids:
        return {}
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(Result.job_id, Result.summary)  # type: ignore[call-overload]
            .where(Result.job_id.in_(ids))  # type: ignore[attr-defined]
        ).all()
    return {int(job_id): dict(summary) for job_id, summary in rows}


def load_arrays(db: Database, job_id: int, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The named arrays of a stored result (missing names are left out)."""
    wanted = list(names)
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(ResultArray.name, ResultArray.encoding, ResultArray.shape,  # type: ignore[call-overload]
                      ResultArray.data)
            .where(ResultArray.job_id == job_id, ResultArray.name.in_(wanted))  # type: ignore[attr-defined]
        ).all()
    return {name: decode(encoding, list(shape), bytes(data)) for name, encoding, shape, data in rows}
