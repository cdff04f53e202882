"""The tables: jobs (the queue itself), job runs (one row per attempt), results, batches, workers,
recordings (uploaded captures).

Times are UTC epoch seconds (``*_at`` columns, float), so leases compare the same way on
SQLite and PostgreSQL. Arrays live in ``result_arrays``: one compact binary row per array.
"""

from enum import StrEnum
from typing import Any

import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import JSONB
from sqlmodel import Field, SQLModel

JSONType = sa.JSON().with_variant(JSONB(), "postgresql")

MAX_ID = 2**31 - 1
"""Ids are 32-bit integers (PostgreSQL ``integer``)."""


class JobStatus(StrEnum):
    """A job's place in its life (``jobs.status``; the stored strings are the values)."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


TERMINAL_STATUSES = (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED)
"""A job in one of these has finished: it never changes again."""


class RunOutcome(StrEnum):
    """How one attempt ended (``job_runs.outcome``; null while running or when unknown)."""

    SUCCEEDED = "succeeded"
    """Its result was stored."""
    FAILED = "failed"
    """A deterministic failure (invalid spec, engine error, time limit): the job failed."""
    CANCELLED = "cancelled"
    """It stopped because cancellation was asked."""
    RELEASED = "released"
    """A draining worker gave the job back to the queue (the attempt does not count)."""
    CRASHED = "crashed"
    """The engine process died: the job is queued again, or failed out of attempts."""
    LOST = "lost"
    """Its lease expired and the job was put back in the queue (the worker died or stalled)."""
    REJECTED = "rejected"
    """Its end could not be written: the lease was no longer this run's."""


class Batch(SQLModel, table=True):
    """A sweep: the cartesian product of ``sweep`` values x ``repeats``, as jobs."""

    __tablename__ = "batches"

    id: int | None = Field(default=None, primary_key=True)
    name: str | None = Field(default=None, max_length=200)
    base: dict[str, Any] = Field(sa_column=sa.Column(JSONType, nullable=False))
    sweep: dict[str, Any] = Field(sa_column=sa.Column(JSONType, nullable=False))
    repeats: int = 1
    job_count: int = 0
    created_at: float = 0.0


class Job(SQLModel, table=True):
    """A submitted run and its place in the queue."""

    __tablename__ = "jobs"
    __table_args__ = (
        sa.Index("ix_jobs_status_id", "status", "id"),
        sa.Index("ix_jobs_batch_id_id", "batch_id", "id"),
    )

    id: int | None = Field(default=None, primary_key=True)
    name: str | None = Field(default=None, max_length=200)
    status: str = Field(default=JobStatus.QUEUED, max_length=16)
    spec: dict[str, Any] = Field(sa_column=sa.Column(JSONType, nullable=False))
    work_units: int = Field(default=0, sa_column=sa.Column(sa.BigInteger, nullable=False))
    batch_id: int | None = Field(default=None, foreign_key="batches.id")
    sweep_point: int | None = None
    repeat: int | None = None
    idempotency_key: str | None = Field(default=None, max_length=200, unique=True)
    body_sha256: str | None = Field(default=None, max_length=64)
    attempts: int = Field(default=0, description="Runs that counted towards max_attempts.")
    claims: int = Field(default=0, description="Times claimed (drain releases included).")
    max_attempts: int = 3
    progress: float = 0.0
    cancel_requested: bool = False
    lease_owner: str | None = Field(default=None, max_length=200)
    lease_expires_at: float | None = None
    error: str | None = None
    created_at: float = 0.0
    started_at: float | None = None
    finished_at: float | None = None
    updated_at: float = 0.0


class JobRun(SQLModel, table=True):
    """One attempt at a job: who ran it, when, and how it ended (``outcome`` null = unknown,
    e.g. the worker was killed)."""

    __tablename__ = "job_runs"
    __table_args__ = (sa.UniqueConstraint("job_id", "claim", name="uq_job_runs_job_claim"),)

    id: int | None = Field(default=None, primary_key=True)
    job_id: int = Field(foreign_key="jobs.id", index=True)
    claim: int
    attempt: int
    worker_id: str = Field(max_length=200)
    started_at: float
    heartbeat_at: float
    ended_at: float | None = None
    outcome: str | None = Field(default=None, max_length=32)


class Result(SQLModel, table=True):
    """The summary of a succeeded job; written in the transaction that marks it succeeded."""

    __tablename__ = "results"

    job_id: int = Field(foreign_key="jobs.id", primary_key=True)
    attempt: int
    worker_id: str = Field(max_length=200)
    summary: dict[str, Any] = Field(sa_column=sa.Column(JSONType, nullable=False))
    created_at: float


class ResultArray(SQLModel, table=True):
    """One array of a result: float32/int32 ``.npy`` bytes, or packed bits for booleans."""

    __tablename__ = "result_arrays"

    job_id: int = Field(foreign_key="jobs.id", primary_key=True)
    name: str = Field(primary_key=True, max_length=64)
    encoding: str = Field(max_length=16)
    shape: list[int] = Field(sa_column=sa.Column(JSONType, nullable=False))
    data: bytes = Field(sa_column=sa.Column(sa.LargeBinary, nullable=False))


class Recording(SQLModel, table=True):
    """An uploaded marker capture (``engine.formats.MarkerRecording``); its arrays are in
    ``recording_arrays`` (``store.recordings``)."""

    __tablename__ = "recordings"

    id: int | None = Field(default=None, primary_key=True)
    name: str | None = Field(default=None, max_length=200)
    format: str = Field(max_length=16)
    labels: list[str] = Field(sa_column=sa.Column(JSONType, nullable=False))
    rate_hz: float
    frames: int
    markers: int
    first_frame: int = 1
    size_bytes: int = Field(default=0, sa_column=sa.Column(sa.BigInteger, nullable=False))
    created_at: float = 0.0


class RecordingArray(SQLModel, table=True):
    """One array of a recording (``.npy`` bytes or packed bits, as ``store.arrays``)."""

    __tablename__ = "recording_arrays"

    recording_id: int = Field(foreign_key="recordings.id", primary_key=True)
    name: str = Field(primary_key=True, max_length=64)
    encoding: str = Field(max_length=16)
    shape: list[int] = Field(sa_column=sa.Column(JSONType, nullable=False))
    data: bytes = Field(sa_column=sa.Column(sa.LargeBinary, nullable=False))


class Worker(SQLModel, table=True):
    """A worker process, as last seen."""

    __tablename__ = "workers"

    id: str = Field(primary_key=True, max_length=200)
    hostname: str = Field(max_length=255)
    pid: int
    started_at: float
    seen_at: float = Field(index=True)
    write_error: str | None = Field(
        default=None, description="The worker's latest failed database write, cleared once its "
        "writes succeed again (what /health reports as degraded).")
    write_error_at: float | None = None


class WriteProbe(SQLModel, table=True):
    """The API's probe write (one row per API host): /health commits it to see whether the
    database takes writes."""

    __tablename__ = "write_probes"

    source: str = Field(primary_key=True, max_length=200)
    written_at: float


# Typed handles on the tables, for SQLAlchemy Core statements (``JOBS.c.status == ...``).
JOBS: sa.Table = Job.__table__  # type: ignore[attr-defined]
RUNS: sa.Table = JobRun.__table__  # type: ignore[attr-defined]
RESULTS: sa.Table = Result.__table__  # type: ignore[attr-defined]
ARRAYS: sa.Table = ResultArray.__table__  # type: ignore[attr-defined]
BATCHES: sa.Table = Batch.__table__  # type: ignore[attr-defined]
WORKERS: sa.Table = Worker.__table__  # type: ignore[attr-defined]
WRITE_PROBES: sa.Table = WriteProbe.__table__  # type: ignore[attr-defined]
RECORDINGS: sa.Table = Recording.__table__  # type: ignore[attr-defined]
RECORDING_ARRAYS: sa.Table = RecordingArray.__table__  # type: ignore[attr-defined]
