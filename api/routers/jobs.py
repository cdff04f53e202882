"""/jobs: submit, read, cancel, list, and the result's summary and series."""

from __future__ import annotations

from typing import Annotated, Literal

import orjson
from fastapi import APIRouter, Header, Path, Query, Request, Response

from api import services
from api.bodies import JsonBodyRoute
from api.deps import DbDep, Read, SettingsDep, Write
from api.formats import (
    MEASUREMENTS,
    SERIES,
    measurements_csv,
    measurements_json,
    series_csv,
    series_json,
)
from api.problems import ProblemError
from api.responses import CSV_200, problems
from api.routers.recordings import scene_from_recording, submit_repair
from api.schemas import (
    JobAccepted,
    JobBody,
    JobOut,
    JobPage,
    Label,
    RepairResultOut,
    ResultOut,
    SeriesOut,
)
from store import queue
from store.models import MAX_ID, JobStatus
from store.recordings import is_repair_summary
from store.results import load_arrays, load_run_summary, load_summary

router = APIRouter(prefix="/jobs", tags=["jobs"], route_class=JsonBodyRoute)

JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="The job's id.")]
Format = Annotated[Literal["json", "csv"] | None, Query(description="Or `Accept: text/csv`.")]
READ_ERRORS = (401, 404, 422)


def wants_csv(request: Request, format_: str | None) -> bool:
    """``?format=csv``, or ``Accept: text/csv`` without ``?format=json``."""
    if format_ is not None:
        return format_ == "csv"
    return "text/csv" in request.headers.get("accept", "")


@router.post("", status_code=202, response_model=JobAccepted, dependencies=[Write],
             responses=problems(401, 409, 413, 422))
def submit(
    body: JobBody,
    response: Response,
    db: DbDep,
    settings: SettingsDep,
    idempotency_key: Annotated[Label | None, Header(description=(
        "The same key and body return the same job, never a second one."))] = None,
) -> JobAccepted:
    """Queue a job (a run, or with `repair` a repair of a recording's gaps). 202 means it is
    committed: it will run."""
    if body.repair is not None:
        job_id, created = submit_repair(db, settings, body, idempotency_key)
    else:
        if body.scene is not None and "recording_id" in body.scene:  # a recording as truth
            body = scene_from_recording(db, body)
        job_id, created = services.submit_job(db, settings, body, idempotency_key)
    response.headers["Location"] = f"/jobs/{job_id}"
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    status = JobStatus.QUEUED if created else services.job_status(db, job_id)
    return JobAccepted(id=job_id, status=status, url=f"/jobs/{job_id}")


@router.get("", response_model=JobPage, dependencies=[Read], responses=problems(401, 422))
def list_jobs(
    db: DbDep,
    status: Annotated[JobStatus | None, Query(description="Only jobs in this status.")] = None,
    batch: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(pattern=r"^[0-9]{1,10}$",
                                        description="next_cursor of the previous page.")] = None,
) -> JobPage:
    """Jobs, newest first."""
    items, next_cursor = services.list_jobs(db, status, batch, limit,
                                            min(int(cursor), MAX_ID) if cursor else None)
    return JobPage(items=items, next_cursor=next_cursor)


@router.get("/{job_id}", response_model=JobOut, dependencies=[Read],
            responses=problems(*READ_ERRORS))
def get_job(job_id: JobId, db: DbDep) -> Response:
    """A job's status, progress, attempts, timestamps and error."""
    # The hot path of polling clients, but a database call: a plain ``def`` runs in the
    # thread pool, so a slow query (a lock wait, a busy PostgreSQL) holds up this request
    # only, never the event loop that serves every other one (/health included).
    return Response(services.get_job_json(db, job_id), media_type="application/json")


@router.post("/{job_id}/cancel", response_model=JobOut, dependencies=[Write],
             responses={202: {"description": "Running: it stops at its next frame.",
                              "model": JobOut}, **problems(401, 404, 409, 422)})
def cancel(job_id: JobId, db: DbDep, response: Response) -> JobOut:
    """Cancel: a queued job at once (200), a running one at its next frame (202)."""
    status = queue.cancel(db, job_id)
    if status is None:
        raise ProblemError(404, f"no job {job_id}", type_="/problems/not-found")
    if status in (JobStatus.SUCCEEDED, JobStatus.FAILED):
        raise ProblemError(409, f"job {job_id} already {status}", type_="/problems/finished",
                           title="Job already finished")
    if status == JobStatus.RUNNING:
        response.status_code = 202
    return services.get_job(db, job_id)


@router.get("/{job_id}/result", response_model=ResultOut | RepairResultOut,
            dependencies=[Read], responses=problems(401, 404, 409, 422))
def result(job_id: JobId, db: DbDep) -> Response:
    """The summary (the engine's ``RunSummary``): per-marker metrics (``smoothed``: the
    smoother's, nested), the hypothesis check, runtimes; a repair job's is a
    ``RepairResultOut`` (``kind: repair``). 409 until succeeded."""
    services.require_succeeded(db, job_id)
    stored = load_summary(db, job_id)
    if stored is not None and is_repair_summary(stored):
        typed = RepairResultOut.model_validate({**stored, "job_id": job_id})
        return Response(typed.model_dump_json(), media_type="application/json")
    summary = load_run_summary(db, job_id)  # a summary stored before RunSummary: converted
    if summary is None:  # succeeded implies a result (same transaction); be safe anyway
        raise ProblemError(409, f"job {job_id} has no stored result", type_="/problems/no-result")
    return Response(orjson.dumps({"job_id": job_id, **summary.to_json()}),
                    media_type="application/json")


def _series(kind: str, job_id: int, db: DbDep, request: Request, format_: str | None) -> Response:
    services.require_succeeded(db, job_id)
    arrays = load_arrays(db, job_id, SERIES[kind].arrays + SERIES[kind].optional)
    missing = [name for name in SERIES[kind].arrays if name not in arrays]
    if missing:
        raise ProblemError(409, f"job {job_id}'s result has no {', '.join(missing)}",
                           type_="/problems/no-result", title="No result")
    if wants_csv(request, format_):
        disposition = f'inline; filename="job-{job_id}-{kind}.csv"'
        return Response(series_csv(kind, arrays), media_type="text/csv",
                        headers={"Content-Disposition": disposition})
    return Response(series_json(kind, job_id, arrays), media_type="application/json")


SERIES_DOCS = {"response_model": SeriesOut, "dependencies": [Read],
               "responses": {**CSV_200, **problems(401, 404, 409, 422)}}


@router.get("/{job_id}/errors", **SERIES_DOCS)  # type: ignore[arg-type]
def errors(job_id: JobId, db: DbDep, request: Request, format: Format = None) -> Response:
    """Per marker, the error in mm per frame (`errors_mm`; null where no truth)."""
    return _series("errors", job_id, db, request, format)


@router.get("/{job_id}/occlusions", **SERIES_DOCS)  # type: ignore[arg-type]
def occlusions(job_id: JobId, db: DbDep, request: Request, format: Format = None) -> Response:
    """The occlusion chronogram (`cameras_not_seeing` per marker per frame), the geometric
    2-camera check (`observable`: two seeing cameras' lines of sight cross at the spec's
    `min_crossing_angle_deg` or more; absent from results stored before it existed) and the
    camera visibility (`visible`, `occluded`: per frame, one boolean per camera)."""
    return _series("occlusions", job_id, db, request, format)


@router.get("/{job_id}/trajectories", **SERIES_DOCS)  # type: ignore[arg-type]
def trajectories(job_id: JobId, db: DbDep, request: Request, format: Format = None) -> Response:
    """Truth and estimates per marker per frame (`truth_m`, `estimates_m`: [x, y], or [x, y, z]
    in a 3D job; CSV: `truth_x_m, truth_y_m[, truth_z_m], estimate_x_m, ...`)."""
    return _series("trajectories", job_id, db, request, format)


@router.get("/{job_id}/ess", **SERIES_DOCS)  # type: ignore[arg-type]
def ess(job_id: JobId, db: DbDep, request: Request, format: Format = None) -> Response:
    """Effective sample size per marker per frame, with the resampled and degenerate flags.
    A method that ran no particle cloud (a Kalman filter, a triangulation, the 3D rigid
    filter: the result's `mean_ess` null) has no ESS: `ess` is null in every frame (its
    degenerate flags still apply)."""
    return _series("ess", job_id, db, request, format)


@router.get("/{job_id}/measurements", **SERIES_DOCS)  # type: ignore[arg-type]
def measurements(job_id: JobId, db: DbDep, request: Request, format: Format = None) -> Response:
    """The measurements the filter used (simulated or uploaded), per marker: `bearings_rad`
    (per frame, one bearing per camera) in a planar job, `centroids_px` (per frame and camera,
    [u, v] pixels) in a 3D one; null = not observed. `measurement` names which. CSV: one row
    per frame, marker and camera (`bearing_rad`, or `u_px`, `v_px`)."""
    services.require_succeeded(db, job_id)
    arrays = load_arrays(db, job_id, MEASUREMENTS)
    if not arrays:
        raise ProblemError(409, f"job {job_id}'s result has no measurements",
                           type_="/problems/no-result", title="No result")
    if wants_csv(request, format):
        disposition = f'inline; filename="job-{job_id}-measurements.csv"'
        return Response(measurements_csv(arrays), media_type="text/csv",
                        headers={"Content-Disposition": disposition})
    return Response(measurements_json(job_id, arrays), media_type="application/json")
