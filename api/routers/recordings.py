"""/recordings: upload a marker capture (C3D, TRC, CSV), read its gaps, download it, delete it;
the repair jobs on them (``POST /jobs`` with ``repair``, ``GET /jobs/{id}/repaired.{fmt}``); and
a job's scene taking a recording as its 3D truth (``"scene": {"recording_id": 7, ...}``).

Uploads: ``multipart/form-data`` (field ``file``; the format from ``?format=``, else the file
name's extension, else the content), or the raw file as the body: ``application/octet-stream``
(with ``?format=c3d|trc|csv``, else recognised from the content) or ``text/csv``. Their size limit
is ``MOCAP_MAX_RECORDING_BYTES`` (64 MiB; 413 above it), not ``MOCAP_MAX_BODY_BYTES``. A file
that cannot be read is a 422 saying what is wrong with it (``engine.formats.FormatError``).
"""

from __future__ import annotations

import email.parser
import email.policy
import math
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from api import services
from api.deps import DbDep, Read, SettingsDep, Write
from api.problems import FieldError, ProblemError
from api.responses import problems
from api.schemas import JobBody, iso
from engine.formats import FormatError, MarkerRecording, detect_format, markers_bytes, read_markers
from store import queue, recordings
from store.db import Database
from store.models import MAX_ID, JobStatus
from store.results import load_arrays, load_summary
from store.settings import Settings

router = APIRouter(prefix="/recordings", tags=["recordings"])
repaired_router = APIRouter(prefix="/jobs", tags=["jobs"])

RecordingId = Annotated[int, Path(ge=1, le=MAX_ID, description="The recording's id.")]
MarkerFormat = Literal["c3d", "trc", "csv"]
FORMATS: tuple[MarkerFormat, ...] = ("c3d", "trc", "csv")
MEDIA_TYPES = {"c3d": "application/octet-stream", "trc": "text/plain; charset=utf-8",
               "csv": "text/csv; charset=utf-8"}
FILE_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "The file.", "content": {
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        "text/plain": {"schema": {"type": "string"}},
        "text/csv": {"schema": {"type": "string"}}}},
}
UPLOAD_BODY = {"requestBody": {"required": True, "content": {
    "multipart/form-data": {"schema": {"type": "object", "required": ["file"], "properties": {
        "file": {"type": "string", "format": "binary"}}}},
    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
    "text/csv": {"schema": {"type": "string"}},
}}}


class MarkerGaps(BaseModel):
    """One marker's share of missing samples."""

    label: str
    missing_fraction: float = Field(ge=0, le=1)
    gap_count: int
    longest_gap_frames: int


class GapOut(BaseModel):
    """A run of missing samples: rows ``start .. start + length - 1`` (from 0; the file's
    frame number is ``first_frame + start``)."""

    marker: str
    start: int
    length: int


class RecordingSummary(BaseModel):
    """An uploaded recording."""

    id: int
    name: str | None
    format: MarkerFormat = Field(description="The format it was uploaded in.")
    frame_count: int
    marker_count: int
    rate_hz: float
    first_frame: int
    duration_s: float
    size_bytes: int
    created_at: Any
    url: str


class RepairJobRef(BaseModel):
    """A repair job on the recording."""

    id: int
    status: JobStatus
    url: str


class RecordingOut(RecordingSummary):
    """A recording: its labels, per-marker missing fraction, every gap and its repair jobs."""

    labels: list[str]
    missing_fraction: float = Field(description="Of all samples.")
    markers: list[MarkerGaps]
    gaps: list[GapOut] = Field(description="By marker, then start.")
    repairs: list[RepairJobRef] = Field(description="Its repair jobs, oldest first.")


class RecordingPage(BaseModel):
    """A page of recordings, newest first."""

    items: list[RecordingSummary]
    next_cursor: str | None = Field(description="Pass as ?cursor= for the next page.")


def _summary(found: Any) -> dict[str, Any]:
    return {"id": int(found.id), "name": found.name, "format": found.format,
            "frame_count": int(found.frames), "marker_count": int(found.markers),
            "rate_hz": float(found.rate_hz), "first_frame": int(found.first_frame),
            "duration_s": float(found.frames) / float(found.rate_hz),
            "size_bytes": int(found.size_bytes), "created_at": iso(found.created_at),
            "url": f"/recordings/{int(found.id)}"}


def _detail(found: Any, recording: MarkerRecording,
            repairs: list[tuple[int, str]]) -> RecordingOut:
    gaps = recording.gaps()
    labels = recording.labels
    fractions = recording.missing_fraction
    markers = []
    for m, label in enumerate(labels):
        mine = [g.length for g in gaps if g.marker == m]
        markers.append(MarkerGaps(label=label, missing_fraction=float(fractions[m]),
                                  gap_count=len(mine), longest_gap_frames=max(mine, default=0)))
    total = float(recording.missing.mean()) if recording.missing.size else 0.0
    return RecordingOut(**_summary(found), labels=list(labels), missing_fraction=total,
                        markers=markers,
                        gaps=[GapOut(marker=labels[g.marker], start=g.start, length=g.length)
                              for g in gaps],
                        repairs=[RepairJobRef(id=job_id, status=JobStatus(status),
                                              url=f"/jobs/{job_id}")
                                 for job_id, status in repairs])


def _not_found(recording_id: int) -> ProblemError:
    return ProblemError(404, f"no recording {recording_id}", type_="/problems/not-found")


def _unreadable(message: str) -> ProblemError:
    return ProblemError(422, f"file: {message}", type_="/problems/invalid-recording",
                        title="Unreadable recording", errors=[FieldError(
                            field="file", pointer="#/file", rule="format", message=message)])


def _multipart_file(body: bytes, content_type: str) -> tuple[bytes, str | None, str | None]:
    """The ``file`` part of a multipart body: ``(bytes, filename, content type)``."""
    parser = email.parser.BytesParser(policy=email.policy.HTTP)
    message = parser.parsebytes(b"Content-Type: " + content_type.encode("latin-1")
                                + b"\r\nMIME-Version: 1.0\r\n\r\n" + body)
    if not message.is_multipart():
        raise _unreadable("the multipart body cannot be parsed (no parts)")
    for part in message.iter_parts():
        if part.get_param("name", header="content-disposition") == "file":
            payload = part.get_payload(decode=True)
            data = payload if isinstance(payload, bytes) else b""
            return data, part.get_filename(), part.get_content_type()
    raise ProblemError(422, "file: the multipart body has no part named 'file'",
                       type_="/problems/invalid-request", title="Invalid request",
                       errors=[FieldError(field="file", pointer="#/file", rule="missing",
                                          message="Field required")])


def _format_of(given: str | None, filename: str | None, content_type: str | None) -> str | None:
    if given is not None:
        return given
    suffix = FilePath(filename or "").suffix.lower().lstrip(".")
    if suffix in FORMATS:
        return suffix
    if content_type == "text/csv":
        return "csv"
    return None


def _read(data: bytes, format_: str | None) -> tuple[MarkerRecording, str]:
    """The recording in ``data`` and its format; 422 when it cannot be read."""
    if not data:
        raise _unreadable("the file is empty")
    try:
        kind = detect_format(data, format_)
        recording = read_markers(data, format=kind)
    except FormatError as error:
        raise _unreadable(error.message) from None
    except Exception as error:  # a parser's own error on a corrupt file is still the file's
        raise _unreadable(f"cannot be read as {format_ or 'a marker file'}: "
                          f"{type(error).__name__}: {error}") from None
    return recording, kind


def _store(db: Database, settings: Settings, data: bytes, content_type: str,
           format_: str | None, name: str | None) -> RecordingOut:
    if len(data) > settings.max_recording_bytes:
        raise ProblemError(413, f"the file is over {settings.max_recording_bytes} bytes "
                           "(MOCAP_MAX_RECORDING_BYTES)", type_="/problems/body-too-large")
    media = content_type.split(";")[0].strip().lower()
    filename = None
    part_type: str | None = media
    if media == "multipart/form-data":
        data, filename, part_type = _multipart_file(data, content_type)
    elif media not in ("application/octet-stream", "text/csv", "text/plain"):
        raise ProblemError(415, "send the file as multipart/form-data (field 'file'), "
                           "application/octet-stream (?format=c3d|trc|csv) or text/csv "
                           f"(got {media or 'no Content-Type'})",
                           type_="/problems/unsupported-media-type")
    recording, format_ = _read(data, _format_of(format_, filename, part_type))
    label = (name or filename or None)
    recording_id = recordings.insert(db, recording, name=label[:200] if label else None,
                                     format_=format_, size_bytes=len(data))
    found = recordings.row(db, recording_id)
    return _detail(found, recording, [])


@router.post("", status_code=201, response_model=RecordingOut, dependencies=[Write],
             openapi_extra=UPLOAD_BODY, responses=problems(401, 413, 415, 422))
async def upload(
    request: Request,
    response: Response,
    db: DbDep,
    settings: SettingsDep,
    format: Annotated[MarkerFormat | None, Query(description=(
        "The file's format (default: the file name's extension, else its content)."))] = None,
    name: Annotated[str | None, Query(max_length=200, description="A label for people.")] = None,
) -> RecordingOut:
    """Upload a marker capture (module docstring): 201 with its gaps and a Location."""
    body = await request.body()
    out = await run_in_threadpool(_store, db, settings, body,
                                  request.headers.get("content-type", ""), format, name)
    response.headers["Location"] = out.url
    return out


@router.get("", response_model=RecordingPage, dependencies=[Read], responses=problems(401, 422))
def list_recordings(
    db: DbDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(pattern=r"^[0-9]{1,10}$",
                                        description="next_cursor of the previous page.")] = None,
) -> RecordingPage:
    """Recordings, newest first."""
    rows, next_cursor = recordings.page(db, limit, min(int(cursor), MAX_ID) if cursor else None)
    return RecordingPage(items=[RecordingSummary(**_summary(r)) for r in rows],
                         next_cursor=None if next_cursor is None else str(next_cursor))


def _load(db: Database, recording_id: int) -> tuple[Any, MarkerRecording]:
    found = recordings.row(db, recording_id)
    recording = None if found is None else recordings.load(db, recording_id)
    if recording is None:
        raise _not_found(recording_id)
    return found, recording


@router.get("/{recording_id}", response_model=RecordingOut, dependencies=[Read],
            responses=problems(401, 404, 422))
def get_recording(recording_id: RecordingId, db: DbDep) -> RecordingOut:
    """Labels, frames, rate, per-marker missing fraction, every gap (start, length) and the
    recording's repair jobs."""
    found, recording = _load(db, recording_id)
    return _detail(found, recording, recordings.repair_jobs(db, recording_id))


def file_response(recording: MarkerRecording, format_: str, stem: str) -> Response:
    """The recording written as ``format_`` (``engine.formats.markers_bytes``), as a download;
    409 when the format cannot hold it (a C3D parameter section holds about 28,000 posterior
    stds: the CSV holds any number)."""
    try:
        data = markers_bytes(recording, format_)
    except (FormatError, ValueError) as error:
        raise ProblemError(409, f"cannot be written as {format_.upper()}: {error}",
                           type_="/problems/not-writable", title="Not writable in this format"
                           ) from None
    return Response(data, media_type=MEDIA_TYPES[format_], headers={
        "Content-Disposition": f'attachment; filename="{stem}.{format_}"'})


@router.get("/{recording_id}/markers", dependencies=[Read],
            responses={**FILE_RESPONSES, **problems(401, 404, 409, 422)})
def markers(
    recording_id: RecordingId,
    db: DbDep,
    format: Annotated[MarkerFormat, Query(description="The file format.")] = "csv",
) -> Response:
    """The recording as a C3D, TRC or CSV file (``engine.formats``)."""
    _, recording = _load(db, recording_id)
    return file_response(recording, format, f"recording-{recording_id}")


@router.delete("/{recording_id}", status_code=204, dependencies=[Write],
               responses=problems(401, 404, 409, 422))
def delete_recording(recording_id: RecordingId, db: DbDep) -> Response:
    """Delete a recording. 409 while a queued or running repair job reads it (finished jobs
    keep their results: their repaired files are still served)."""
    if recordings.row(db, recording_id) is None:
        raise _not_found(recording_id)
    using = recordings.active_jobs_using(db, recording_id)
    if using:
        raise ProblemError(409, f"recording {recording_id} is used by queued or running job(s) "
                           f"{', '.join(map(str, using))}: cancel them or wait for them to end",
                           type_="/problems/recording-in-use", title="Recording in use")
    if not recordings.delete(db, recording_id):
        raise _not_found(recording_id)
    return Response(status_code=204)


# -- repair jobs -------------------------------------------------------------------------------
def _invalid(field: str, rule: str, message: str) -> ProblemError:
    pointer = "#/" + field.replace(".", "/").replace("[", "/").replace("]", "")
    return ProblemError(422, f"{field}: {message}", type_="/problems/invalid-request",
                        title="Invalid request",
                        errors=[FieldError(field=field, pointer=pointer, rule=rule,
                                           message=message)])


def submit_repair(
    db: Database, settings: Settings, body: JobBody, idempotency_key: str | None
) -> tuple[int, bool]:
    """Validate and enqueue a repair job (``body.repair``); ``(id, created)``."""
    repair = body.repair
    assert repair is not None
    others = sorted(body.model_fields_set - {"name", "repair"})
    if others:
        raise _invalid(others[0], "not_used_by_repair",
                       "a repair job takes only 'name' and 'repair'")
    found = recordings.row(db, repair.recording_id)
    if found is None:
        raise _invalid("repair.recording_id", "unknown_recording",
                       f"no recording {repair.recording_id}")
    labels = set(found.labels)
    if repair.clusters != "auto":
        for i, cluster in enumerate(repair.clusters):
            for j, label in enumerate(cluster):
                if label not in labels:
                    raise _invalid(f"repair.clusters[{i}][{j}]", "unknown_label",
                                   f"no marker {label!r} in recording {repair.recording_id}")
    new = queue.NewJob(
        spec={"repair": repair.model_dump(mode="json")},
        work_units=int(found.frames) * int(found.markers), name=body.name,
        idempotency_key=idempotency_key,
        body_sha256=(services.body_sha256(body.model_dump(mode="json"))
                     if idempotency_key else None),
    )
    try:
        return queue.submit(db, new, max_attempts=settings.max_attempts)
    except queue.IdempotencyConflictError as conflict:
        raise ProblemError(409, str(conflict), type_="/problems/idempotency-key-reused",
                           title="Idempotency-Key reused") from None


FRAME_PERIOD_REL_TOL = 1e-6
"""A given ``scene.frame_period_s`` agrees with a recording's ``1 / rate_hz`` within this
relative tolerance (0.008333 s for 120 Hz does not; 0.0083333333 does)."""


def scene_from_recording(db: Database, body: JobBody) -> JobBody:
    """A job whose scene names ``recording_id``: the recording's trajectories become the scene's
    3D truth, ``motion: {"kind": "explicit", "positions_m": ...}`` (null where the recording
    has no sample: no truth there), the rest of the scene (cameras, occluders, a preset, ...)
    as given; its frame rate sets ``frame_period_s`` (``1 / rate_hz``, over a preset's). 422
    naming ``scene.recording_id`` for an unknown recording, ``scene.motion`` when a motion is
    given too, ``scene.frame_period_s`` when one is given that contradicts the recording's rate
    (as a contradicting ``scene.frames`` is)."""
    scene = dict(body.scene or {})
    recording_id = scene.pop("recording_id")
    if not isinstance(recording_id, int) or isinstance(recording_id, bool) or not (
            1 <= recording_id <= MAX_ID):
        raise _invalid("scene.recording_id", "int_type", f"a recording id (1 .. {MAX_ID})")
    if "motion" in scene:
        raise _invalid("scene.motion", "not_with_recording",
                       "the recording is the scene's motion: give one or the other")
    recording = recordings.load(db, recording_id)
    if recording is None:
        raise _invalid("scene.recording_id", "unknown_recording", f"no recording {recording_id}")
    period_s = 1.0 / float(recording.rate_hz)
    given = scene.get("frame_period_s")
    if given is not None and not (
            isinstance(given, int | float) and not isinstance(given, bool)
            and math.isclose(float(given), period_s, rel_tol=FRAME_PERIOD_REL_TOL)):
        raise _invalid("scene.frame_period_s", "contradicts_recording",
                       f"{given!r} contradicts recording {recording_id}, recorded at "
                       f"{float(recording.rate_hz):g} Hz (a frame every {period_s:.6g} s): "
                       "leave scene.frame_period_s out or give the recording's")
    positions = [[[None, None, None] if math.isnan(sample[0]) else [float(v) for v in sample]
                  for sample in frame] for frame in recording.positions_m.tolist()]
    scene["motion"] = {"kind": "explicit", "positions_m": positions}
    scene["frame_period_s"] = period_s
    return body.model_copy(update={"scene": scene})


@repaired_router.get("/{job_id}/repaired.{format}", dependencies=[Read],
                     responses={**FILE_RESPONSES, **problems(401, 404, 409, 422)})
def repaired(
    job_id: Annotated[int, Path(ge=1, le=MAX_ID, description="The job's id.")],
    format: Annotated[MarkerFormat, Path(description="The file format.")],
    db: DbDep,
) -> Response:
    """A finished repair job's repaired capture: C3D (filled samples marked, see README
    "Recordings and repair"), TRC, or CSV (with ``filled`` and ``std_mm`` columns)."""
    services.require_succeeded(db, job_id)
    summary = load_summary(db, job_id)
    if summary is None or not recordings.is_repair_summary(summary):
        raise ProblemError(409, f"job {job_id} is not a repair job", type_="/problems/no-result",
                           title="Not a repair job")
    arrays = load_arrays(db, job_id, recordings.REPAIR_ARRAY_NAMES)
    return file_response(recordings.repaired_recording(summary, arrays), format,
                         f"job-{job_id}-repaired")
