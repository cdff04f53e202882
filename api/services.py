"""What the routers do, kept out of them: validation, budget, job reads, batch creation."""

from __future__ import annotations

import hashlib
from typing import Any

import orjson
import sqlalchemy as sa
from pydantic import ValidationError

from api.problems import FieldError, ProblemError, field_errors
from api.schemas import BatchBody, JobBody, JobOut, JobSummary, iso
from engine import RunSpec, SpecError
from engine.run import check_budget, check_runnable
from engine.spec import MAX_SEED
from store import batches, queue
from store.db import Database
from store.models import BATCHES, JOBS, TERMINAL_STATUSES, JobStatus
from store.results import load_run_summaries
from store.settings import Settings


def body_sha256(body: Any) -> str:
    """A stable hash of a request body (for idempotency keys)."""
    return hashlib.sha256(orjson.dumps(body, option=orjson.OPT_SORT_KEYS)).hexdigest()


def validate_job(
    body: dict[str, Any], settings: Settings, prefix: tuple[Any, ...] = ()
) -> tuple[dict[str, Any], int]:
    """The engine's validation of a job body, then the work budget: ``(spec JSON, units)``.
    422 naming the field for an invalid spec, 413 for one over the budget."""
    try:
        spec = RunSpec.model_validate(body)
    except ValidationError as error:
        errors = field_errors(error.errors(), prefix, data=body)
        raise ProblemError(422, "; ".join(f"{e.field}: {e.message}" for e in errors[:5]),
                           type_="/problems/invalid-request", title="Invalid request",
                           errors=errors) from None

    def spec_problem(
        error: SpecError, status: int, type_: str, title: str, rule: str
    ) -> ProblemError:
        field = ".".join(str(p) for p in prefix) + ("." if prefix else "") + error.field
        return ProblemError(
            status, f"{field}: {error.message}", type_=type_, title=title,
            errors=[FieldError(field=field, pointer="#/" + field.replace(".", "/"),
                               rule=rule, message=error.message)],
        )

    try:  # once per submission; the units it counts are the job's work_units
        units = check_budget(spec, settings.max_work_units)
    except SpecError as error:
        raise spec_problem(error, 413, "/problems/over-work-budget", "Over the work budget",
                           "work_budget") from None
    try:  # what validates field by field but cannot run fails here, not in a worker
        check_runnable(spec)
    except SpecError as error:
        raise spec_problem(error, 422, "/problems/invalid-request", "Invalid request",
                           "runnable") from None
    return spec.model_dump(mode="json"), units


def submit_job(
    db: Database, settings: Settings, body: JobBody, idempotency_key: str | None
) -> tuple[int, bool]:
    """Validate and enqueue a job; ``(id, created)``."""
    spec, units = validate_job(body.run_spec_input(), settings)
    new = queue.NewJob(
        spec=spec, work_units=units, name=body.name, idempotency_key=idempotency_key,
        body_sha256=body_sha256(body.model_dump(mode="json")) if idempotency_key else None,
    )
    try:
        return queue.submit(db, new, max_attempts=settings.max_attempts)
    except queue.IdempotencyConflictError as conflict:
        raise ProblemError(409, str(conflict), type_="/problems/idempotency-key-reused",
                           title="Idempotency-Key reused") from None


def _summary_fields(job: Any) -> dict[str, Any]:
    return {
        "id": job.id, "name": job.name, "status": job.status, "progress": job.progress,
        "attempts": job.attempts, "max_attempts": job.max_attempts,
        "cancel_requested": job.cancel_requested, "error": job.error,
        "batch_id": job.batch_id, "sweep_point": job.sweep_point, "repeat": job.repeat,
        "work_units": job.work_units, "created_at": iso(job.created_at),
        "started_at": iso(job.started_at), "finished_at": iso(job.finished_at),
        "updated_at": iso(job.updated_at),
    }


SUMMARY_COLUMNS = [c for c in JOBS.c if c.name != "spec"]


def _job_row(db: Database, job_id: int) -> Any:
    with db.reading() as connection:
        job = connection.execute(sa.select(JOBS).where(JOBS.c.id == job_id)).first()
    if job is None:
        raise ProblemError(404, f"no job {job_id}", type_="/problems/not-found")
    return job


def get_job(db: Database, job_id: int) -> JobOut:
    """A job, or 404."""
    job = _job_row(db, job_id)
    return JobOut(**_summary_fields(job), spec=job.spec)


def get_job_json(db: Database, job_id: int) -> bytes:
    """A job as JSON bytes, the shape of JobOut, without a pydantic round trip (the hot
    path of clients polling a job)."""
    job = _job_row(db, job_id)
    fields = _summary_fields(job)
    for key in ("created_at", "started_at", "finished_at", "updated_at"):
        value = fields[key]
        fields[key] = None if value is None else value.isoformat().replace("+00:00", "Z")
    fields["spec"] = job.spec
    return orjson.dumps(fields)


def job_status(db: Database, job_id: int) -> JobStatus:
    """A job's status, or 404."""
    with db.reading() as connection:
        status = connection.execute(
            sa.select(JOBS.c.status).where(JOBS.c.id == job_id)
        ).scalar_one_or_none()
    if status is None:
        raise ProblemError(404, f"no job {job_id}", type_="/problems/not-found")
    return JobStatus(status)


def require_succeeded(db: Database, job_id: int) -> None:
    """404 for no such job, 409 while the job has no result."""
    status = job_status(db, job_id)
    if status != JobStatus.SUCCEEDED:
        raise ProblemError(409, f"job {job_id} is {status}: it has no result "
                           + ("yet" if status in (JobStatus.QUEUED, JobStatus.RUNNING)
                              else "(it did not succeed)"),
                           type_="/problems/no-result", title="No result")


def list_jobs(
    db: Database, status: str | None, batch: int | None, limit: int, cursor: int | None
) -> tuple[list[JobSummary], str | None]:
    """Newest first; ``cursor`` is the last id of the previous page."""
    query = sa.select(*SUMMARY_COLUMNS).order_by(JOBS.c.id.desc()).limit(limit + 1)
    if status is not None:
        query = query.where(JOBS.c.status == status)
    if batch is not None:
        query = query.where(JOBS.c.batch_id == batch)
    if cursor is not None:
        query = query.where(JOBS.c.id < cursor)
    with db.reading() as connection:
        rows = connection.execute(query).all()
    items = [JobSummary(**_summary_fields(r)) for r in rows[:limit]]
    next_cursor = str(items[-1].id) if len(rows) > limit and items else None
    return items, next_cursor


def _invalid(errors: list[FieldError]) -> ProblemError:
    return ProblemError(422, "; ".join(f"{e.field}: {e.message}" for e in errors[:5]),
                        type_="/problems/invalid-request", title="Invalid request", errors=errors)


def _sweep_key_field(key: str) -> tuple[str, str]:
    """``(field, pointer)`` naming a sweep key itself: ``sweep["KEY"]``."""
    return (f"sweep[{orjson.dumps(key).decode()}]",
            "#/sweep/" + key.replace("~", "~0").replace("/", "~1"))


def _check_sweep(body: BatchBody) -> int:
    """Every sweep key is a path into the job body and has values; the number of points."""
    errors = []
    points = 1
    for key, values in body.sweep.items():
        problem = batches.sweep_key_problem(key, list(body.sweep))
        if problem is not None:
            field, pointer = _sweep_key_field(key)
            errors.append(FieldError(field=field, pointer=pointer, rule=problem[0],
                                     message=problem[1]))
        elif not values:
            errors.append(FieldError(field=f"sweep.{key}", pointer=_sweep_key_field(key)[1],
                                     rule="too_short", message="needs at least one value"))
        points *= len(values)
    if errors:
        raise _invalid(errors)
    return points


def _check_seeds(seed: int, repeats: int, seed_field: str, seed_pointer: str) -> None:
    """Repeat r runs with seed + r: the last repeat's seed must be a valid seed too."""
    last = seed + repeats - 1
    if last <= MAX_SEED:
        return
    message = (f"repeat {repeats - 1} would run with seed {seed} + {repeats - 1} = {last}, "
               f"over the seed maximum {MAX_SEED}: lower the seed or the repeats")
    raise _invalid([
        FieldError(field="repeats", pointer="#/repeats", rule="seed_range", message=message),
        FieldError(field=seed_field, pointer=seed_pointer, rule="seed_range",
                   message=f"at most {MAX_SEED - repeats + 1} with {repeats} repeats"),
    ])


def create_batch(db: Database, settings: Settings, body: BatchBody) -> tuple[int, int]:
    """Validate every job of the sweep (each point in full; its repeats differ only by seed,
    so the last repeat's seed bounds them), then insert the batch and its jobs in one
    transaction: ``(batch id, job count)``."""
    count = _check_sweep(body) * body.repeats
    if count > settings.max_batch_jobs:
        raise ProblemError(413, f"the batch would create {count} jobs; the limit is "
                           f"{settings.max_batch_jobs} (MOCAP_MAX_BATCH_JOBS)",
                           type_="/problems/batch-too-large", title="Batch too large")
    base = body.base.model_dump(mode="json", exclude_none=True)
    name = base.pop("name", None)
    expanded = batches.expand(base, body.sweep, body.repeats)
    validated: list[tuple[batches.SweepJob, dict[str, Any], int]] = []
    spec: dict[str, Any] = {}
    units = 0
    for job in expanded:
        if job.repeat == 0:  # repeats differ only by seed
            spec, units = _validate_point(job, body, settings)
            if "seed" in body.sweep:
                index = batches.point_indices(body.sweep, job.point)["seed"]
                _check_seeds(spec["seed"], body.repeats, f"sweep.seed[{index}]",
                             f"#/sweep/seed/{index}")
            else:
                _check_seeds(spec["seed"], body.repeats, "base.seed", "#/base/seed")
        validated.append((job, {**spec, "seed": spec["seed"] + job.repeat}, units))
    with db.writing() as connection:
        batch_id = int(connection.execute(
            sa.insert(BATCHES).values(name=body.name, base=base, sweep=body.sweep,
                                    repeats=body.repeats, job_count=count,
                                    created_at=queue.clock(db))
            .returning(BATCHES.c.id)
        ).scalar_one())
        queue.submit_many(connection, [
            queue.NewJob(spec=spec, work_units=units, name=name, batch_id=batch_id,
                         sweep_point=job.point, repeat=job.repeat)
            for job, spec, units in validated
        ], max_attempts=settings.max_attempts)
    return batch_id, count


def _within(field: str, key: str) -> bool:
    """Whether an error on ``field`` is about sweep key ``key``: the field is the key, lies
    inside it, or contains it (a swept value replaced the object the key reaches into)."""
    return field == key or field.startswith((key + ".", key + "[")) or key.startswith(
        field + ".")


def _validate_point(
    job: batches.SweepJob, body: BatchBody, settings: Settings
) -> tuple[dict[str, Any], int]:
    """Validate one sweep point; an error caused by a swept value names ``sweep.KEY[i]``,
    one of the base ``base.FIELD``."""
    try:
        return validate_job(job.body, settings)
    except ProblemError as problem:
        indices = batches.point_indices(body.sweep, job.point)
        for error in problem.errors or []:
            for key in job.params:
                if _within(error.field, key):
                    # The path inside the swept value, if the error lies inside it.
                    inside = error.field.startswith((key + ".", key + "["))
                    key_pointer = "#/" + "/".join(
                        name.replace("~", "~0").replace("/", "~1") for name in key.split("."))
                    index = indices[key]
                    error.field = f"sweep.{key}[{index}]" + (
                        error.field[len(key):] if inside else "")
                    error.pointer = f"{_sweep_key_field(key)[1]}/{index}" + (
                        error.pointer[len(key_pointer):] if inside
                        and error.pointer.startswith(key_pointer) else "")
                    break
            else:
                error.field = f"base.{error.field}"
                error.pointer = "#/base/" + error.pointer.removeprefix("#/")
        if problem.errors:
            problem.detail = "; ".join(f"{e.field}: {e.message}" for e in problem.errors[:5])
        raise


def batch_counts(db: Database, batch_id: int) -> dict[str, int]:
    """A batch's jobs by status."""
    with db.reading() as connection:
        rows = connection.execute(
            sa.select(JOBS.c.status, sa.func.count()).where(JOBS.c.batch_id == batch_id)
            .group_by(JOBS.c.status)
        ).all()
    return {str(status): int(n) for status, n in rows}


def batch_state(
    db: Database, batch_id: int
) -> tuple[Any, dict[str, int], list[dict[str, Any]] | None, bool]:
    """A batch, its job counts by status, its table over the jobs finished so far (None
    while none has finished), and whether every job has finished."""
    with db.reading() as connection:
        batch = connection.execute(sa.select(BATCHES).where(BATCHES.c.id == batch_id)).first()
        if batch is None:
            raise ProblemError(404, f"no batch {batch_id}", type_="/problems/not-found")
        jobs = connection.execute(
            sa.select(JOBS.c.id, JOBS.c.sweep_point, JOBS.c.status)
            .where(JOBS.c.batch_id == batch_id)
        ).all()
    counts: dict[str, int] = {}
    for job in jobs:
        counts[str(job[2])] = counts.get(str(job[2]), 0) + 1
    finished = sum(n for s, n in counts.items() if s in TERMINAL_STATUSES)
    table = None
    if finished:  # finished jobs never change: their results can be read apart
        summaries = load_run_summaries(db, [j[0] for j in jobs if j[2] == JobStatus.SUCCEEDED])
        table = batches.aggregate(
            batches.sweep_points(batch.sweep),
            [(int(j[1]), str(j[2]), summaries.get(int(j[0]))) for j in jobs],
        )
    return batch, counts, table, finished == batch.job_count


def on_thesis_presets(base: dict[str, Any], sweep: dict[str, list[Any]]) -> bool:
    """Whether every run of a batch is on one of the thesis' planar presets (seed-cube and its
    variants, the corridors: ``engine.presets.PLANAR_PRESETS``, bearing cameras): only then
    are the thesis' own numbers (``engine.thesis_reference``) drawn over its table. A base or
    point on a 3D preset, with pinhole cameras or without a preset is not. The swept scene
    paths (``scene``, ``scene.preset``, ``scene.cameras``) are checked value by value."""
    from engine.presets import PLANAR_PRESETS
    from engine.spec import scene_dimension

    scene = base.get("scene")
    scene = scene if isinstance(scene, dict) else {}
    looks = [{"preset": scene.get("preset"), "cameras": scene.get("cameras")}]
    for key, values in sweep.items():
        for value in values:
            if key == "scene" and isinstance(value, dict):
                looks.append({"preset": value.get("preset"), "cameras": value.get("cameras")})
            elif key == "scene.preset":
                looks.append({**looks[0], "preset": value})
            elif key == "scene.cameras":
                looks.append({**looks[0], "cameras": value})
    return all(isinstance(look["preset"], str) and look["preset"] in PLANAR_PRESETS
               and scene_dimension({k: v for k, v in look.items() if v is not None}) == 2
               for look in looks)
