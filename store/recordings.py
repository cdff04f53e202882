"""Uploaded marker captures (``recordings``, ``recording_arrays``) and the repair jobs run on them.

A recording is an ``engine.formats.MarkerRecording``: the row holds what lists and pages need
(labels, rate, frames, markers, first frame, the upload's format and size), the arrays live in
``recording_arrays`` as ``.npy`` bytes (``positions_m`` ``(T, M, 3)`` kept in float64, so a
download writes back exactly what was read; ``filled`` as packed bits, ``std_m`` float64 when
the file carried them), never pickled.

A repair job's spec is ``{"repair": {"recording_id", "method", "clusters", "max_fill_std_mm",
"max_gap_frames"}}``; the worker's engine process runs it with ``repair_job``: it reads the
recording, runs ``engine.repair.REPAIR_METHODS[method]`` and returns the ``RepairSummary`` and
the result's arrays (``positions_m`` float64, ``std_mm`` float64 (NaN: measured, or no std),
``filled`` bits), stored like any job's result. The summary carries the labels, rate and first
frame, so the repaired files are served even after the recording is deleted.
"""

from __future__ import annotations

import io
import time
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from pydantic import BaseModel, ConfigDict, Field

from engine.formats.recording import MarkerRecording
from store.arrays import BITS, NPY, decode
from store.db import Database
from store.models import JOBS, RECORDING_ARRAYS, RECORDINGS, JobStatus
from store.queue import EncodedArrays, clock_value

RECORDING_ARRAY_NAMES = ("positions_m", "filled", "std_m")
REPAIR_ARRAY_NAMES = ("positions_m", "std_mm", "filled")
CAUSES = ("never_seen", "out_of_volume", "too_uncertain", "not_fillable")


def encode_exact(array: np.ndarray) -> tuple[str, list[int], bytes]:
    """``(encoding, shape, data)`` keeping float64 (``store.arrays.encode`` narrows to float32);
    booleans as packed bits. Read back with ``store.arrays.decode``."""
    shape = [int(n) for n in array.shape]
    if array.dtype == np.bool_:
        return BITS, shape, np.packbits(array.reshape(-1)).tobytes()
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array, dtype=np.float64), allow_pickle=False)
    return NPY, shape, buffer.getvalue()


def insert(db: Database, recording: MarkerRecording, *, name: str | None, format_: str,
           size_bytes: int) -> int:
    """Store a recording; its id."""
    arrays: dict[str, np.ndarray] = {"positions_m": recording.positions_m}
    if recording.filled is not None:
        arrays["filled"] = recording.filled
    if recording.std_m is not None:
        arrays["std_m"] = recording.std_m
    with db.writing() as connection:
        recording_id = int(connection.execute(sa.insert(RECORDINGS).values(
            name=name, format=format_, labels=list(recording.labels),
            rate_hz=recording.rate_hz, frames=recording.frames, markers=recording.markers,
            first_frame=recording.first_frame, size_bytes=size_bytes,
            created_at=clock_value(connection),
        ).returning(RECORDINGS.c.id)).scalar_one())
        connection.execute(sa.insert(RECORDING_ARRAYS), [
            {"recording_id": recording_id, "name": key, "encoding": encoding, "shape": shape,
             "data": data}
            for key, (encoding, shape, data) in
            ((key, encode_exact(np.asarray(value))) for key, value in arrays.items())
        ])
    return recording_id


def row(db: Database, recording_id: int) -> Any | None:
    """The recording's row (no arrays), or None."""
    with db.reading() as connection:
        return connection.execute(
            sa.select(RECORDINGS).where(RECORDINGS.c.id == recording_id)).first()


def page(db: Database, limit: int, cursor: int | None) -> tuple[list[Any], int | None]:
    """Rows newest first after ``cursor`` (the last id of the previous page) and the next
    cursor (None on the last page)."""
    query = sa.select(RECORDINGS).order_by(RECORDINGS.c.id.desc()).limit(limit + 1)
    if cursor is not None:
        query = query.where(RECORDINGS.c.id < cursor)
    with db.reading() as connection:
        rows = list(connection.execute(query).all())
    items = rows[:limit]
    return items, (int(items[-1].id) if len(rows) > limit and items else None)


def load(db: Database, recording_id: int) -> MarkerRecording | None:
    """The stored recording, or None."""
    found = row(db, recording_id)
    if found is None:
        return None
    with db.reading() as connection:
        stored = connection.execute(
            sa.select(RECORDING_ARRAYS.c.name, RECORDING_ARRAYS.c.encoding,
                      RECORDING_ARRAYS.c.shape, RECORDING_ARRAYS.c.data)
            .where(RECORDING_ARRAYS.c.recording_id == recording_id)).all()
    arrays = {name: decode(encoding, list(shape), bytes(data))
              for name, encoding, shape, data in stored}
    return MarkerRecording(
        labels=tuple(found.labels), rate_hz=float(found.rate_hz),
        positions_m=arrays["positions_m"].astype(float), first_frame=int(found.first_frame),
        filled=arrays.get("filled"), std_m=arrays.get("std_m"))


def repair_jobs(db: Database, recording_id: int) -> list[tuple[int, str]]:
    """``(id, status)`` of the repair jobs on the recording, oldest first (the spec's
    ``repair.recording_id``: ``json_extract`` on SQLite, ``#>`` on PostgreSQL)."""
    recording = JOBS.c.spec[("repair", "recording_id")].as_integer()
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(JOBS.c.id, JOBS.c.status).where(recording == recording_id)
            .order_by(JOBS.c.id)).all()
    return [(int(job_id), str(status)) for job_id, status in rows]


def active_jobs_using(db: Database, recording_id: int) -> list[int]:
    """Queued or running repair jobs on the recording (they would read it), by id."""
    return [job_id for job_id, status in repair_jobs(db, recording_id)
            if status in (JobStatus.QUEUED, JobStatus.RUNNING)]


def delete(db: Database, recording_id: int) -> bool:
    """Delete a recording and its arrays; False when there was none."""
    with db.writing() as connection:
        connection.execute(sa.delete(RECORDING_ARRAYS)
                           .where(RECORDING_ARRAYS.c.recording_id == recording_id))
        gone = connection.execute(sa.delete(RECORDINGS).where(RECORDINGS.c.id == recording_id))
    return bool(gone.rowcount)


# -- repair jobs -------------------------------------------------------------------------------
class StillMissing(BaseModel):
    """A marker's samples still missing after the repair, by cause (``engine.repair.result``):
    ``never_seen`` (no sample in the whole capture), ``out_of_volume`` (no marker visible in
    the frame), ``too_uncertain`` (posterior std over ``max_fill_std_mm``), ``not_fillable``
    (the method cannot fill it: outside the first/last sample, too few donors, too long)."""

    model_config = ConfigDict(extra="forbid")

    never_seen: int
    out_of_volume: int
    too_uncertain: int
    not_fillable: int


class RepairMarker(BaseModel):
    """One marker's repair."""

    model_config = ConfigDict(extra="forbid")

    label: str
    missing: int = Field(description="Samples missing in the recording.")
    filled: int = Field(description="Samples the repair filled.")
    still_missing: StillMissing
    model: str = Field(description="The model that filled it (smoother: rigid, pca, dynamics; "
                                   "'' where nothing was filled).")
    fill_std_mm_median: float | None = Field(
        description="Median posterior std of the filled samples (null: the method gives none).")
    fill_std_mm_max: float | None


class RepairSummary(BaseModel):
    """A repair job's result summary (``GET /jobs/{id}/result``)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["repair"] = "repair"
    recording_id: int
    method: str
    clusters: Literal["auto"] | list[list[str]]
    max_fill_std_mm: float
    max_gap_frames: int | None
    labels: list[str]
    rate_hz: float
    first_frame: int
    frame_count: int
    marker_count: int
    missing: int = Field(description="Samples missing before the repair.")
    filled: int
    still_missing: StillMissing
    markers: list[RepairMarker]
    runtime_s: float


class RecordingGoneError(Exception):
    """The repair's recording no longer exists."""


def repair_job(db: Database, spec: dict[str, Any]) -> tuple[dict[str, Any], EncodedArrays]:
    """Run a repair job's spec (module docstring): ``(summary JSON, encoded arrays)``."""
    from engine.repair import REPAIR_METHODS, RepairOptions

    repair = spec["repair"]
    recording = load(db, int(repair["recording_id"]))
    if recording is None:
        raise RecordingGoneError(f"recording {repair['recording_id']} no longer exists")
    clusters = repair.get("clusters", "auto")
    index = {label: m for m, label in enumerate(recording.labels)}
    cluster_indices: Sequence[Sequence[int]] | None = (
        None if clusters == "auto" else [[index[label] for label in c] for c in clusters])
    options = RepairOptions(max_fill_std_m=float(repair.get("max_fill_std_mm", 10.0)) / 1000,
                            max_gap_frames=repair.get("max_gap_frames"))
    method = REPAIR_METHODS[repair["method"]]
    started = time.perf_counter()
    result = method.repair(recording.positions_m, recording.rate_hz, cluster_indices, options)
    runtime_s = time.perf_counter() - started
    std_mm = np.where(result.filled, result.std_m * 1000, np.nan)
    std_mm = np.where(np.isfinite(result.positions_m[..., 0]) & ~result.filled,
                      np.nan, std_mm)
    counts = result.counts()
    missing = recording.missing.sum(axis=0)
    markers = []
    for m, label in enumerate(recording.labels):
        filled_std = std_mm[result.filled[:, m], m]
        filled_std = filled_std[np.isfinite(filled_std)]
        markers.append(RepairMarker(
            label=label, missing=int(missing[m]), filled=counts["filled"][m],
            still_missing=StillMissing(**{c: counts[c][m] for c in CAUSES}),
            model=result.models[m] if m < len(result.models) else "",
            fill_std_mm_median=float(np.median(filled_std)) if filled_std.size else None,
            fill_std_mm_max=float(filled_std.max()) if filled_std.size else None))
    summary = RepairSummary(
        recording_id=int(repair["recording_id"]), method=method.name, clusters=clusters,
        max_fill_std_mm=options.max_fill_std_m * 1000, max_gap_frames=options.max_gap_frames,
        labels=list(recording.labels), rate_hz=recording.rate_hz,
        first_frame=recording.first_frame, frame_count=recording.frames,
        marker_count=recording.markers, missing=int(missing.sum()),
        filled=int(sum(counts["filled"])),
        still_missing=StillMissing(**{c: int(sum(counts[c])) for c in CAUSES}),
        markers=markers, runtime_s=runtime_s)
    arrays = {"positions_m": encode_exact(result.positions_m),
              "std_mm": encode_exact(std_mm),
              "filled": encode_exact(result.filled)}
    return summary.model_dump(mode="json"), arrays


def is_repair_summary(summary: dict[str, Any]) -> bool:
    """Whether a stored result summary is a repair job's."""
    return summary.get("kind") == "repair"


def repaired_recording(summary: dict[str, Any], arrays: dict[str, np.ndarray]) -> MarkerRecording:
    """A repair job's result as a recording (filled samples and their std marked)."""
    typed = RepairSummary.model_validate(summary)
    positions = arrays["positions_m"].astype(float)
    std_mm = arrays["std_mm"].astype(float)
    return MarkerRecording(labels=tuple(typed.labels), rate_hz=typed.rate_hz,
                           positions_m=positions, first_frame=typed.first_frame,
                           filled=arrays["filled"], std_m=std_mm / 1000)
