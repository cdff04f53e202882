"""The dashboard (a static page at ``/``), what it draws from, and report figures.

The page is plain HTML + JavaScript with uPlot vendored under ``api/static/vendor`` (no build
step, no CDN). Besides the series endpoints it reads the scene geometry and the stored
particle-cloud samples; figures are rendered server-side with matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import orjson
from fastapi import APIRouter, FastAPI, Query, Response
from fastapi import Path as FastApiPath
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from api import services
from api.deps import DbDep, Read
from api.problems import ProblemError
from api.responses import problems
from api.routers.jobs import JobId
from engine.scene import Scene, build_scene
from engine.spec import RunSpec, stored_run_spec
from engine.thesis_reference import reference_values
from figures import FORMATS, RUN_FIGURES, render, study_figure
from figures.repair_figure import repair_figure
from figures.run_figures import Arrays, camera_figure
from figures.study_figure import Reference
from figures.views3d import camera_view, cameras_json, is_pinhole, occluders_json
from store.models import MAX_ID
from store.recordings import REPAIR_ARRAY_NAMES, RepairSummary, is_repair_summary
from store.results import load_arrays, load_run_summary, load_served_summary, load_summary

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
BatchId = Annotated[int, FastApiPath(ge=1, le=MAX_ID, description="The batch's id.")]
router = APIRouter(tags=["dashboard"])
FigureFormat = Literal["png", "svg"]
FIGURE_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"description": "The figure.", "content": {media: {} for media in FORMATS.values()}},
    **problems(401, 404, 409, 422),
}


def install(app: FastAPI) -> None:
    """Serve the page at ``/`` and its assets under ``/static``."""
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.include_router(router)


@router.get("/", include_in_schema=False)
def index() -> FileResponse:
    """The dashboard."""
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")


def _run_spec(db: DbDep, job_id: int) -> RunSpec:
    return stored_run_spec(services.get_job(db, job_id).spec)


def _json(body: Any) -> Response:
    return Response(
        orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY), media_type="application/json"
    )


def _room(built: Scene) -> dict[str, Any] | None:
    """A 3D scene's room (``figures.views3d``): the pinhole cameras (centres, frusta at
    ``frustum_depth_m``, image sizes, intrinsics, extrinsics) and the occluders (boxes with
    their edges, polygons); None for a planar scene."""
    if not is_pinhole(built):
        return None
    return {"cameras": cameras_json(built), "occluders": occluders_json(built)}


@router.get("/jobs/{job_id}/scene", dependencies=[Read], responses=problems(401, 404, 422))
def scene(job_id: JobId, db: DbDep) -> Response:
    """The job's cameras (`cameras_m`, C x [x, y] or [x, y, z]) and planar obstacles
    (`obstacles_m`, K x 2 x [x, y]; none in 3D), the dimension D and, for a 3D scene, `room`:
    the cameras' frusta and intrinsics and the occluders (boxes, polygons); null in 2D."""
    built = build_scene(_run_spec(db, job_id).scene)
    return _json({"job_id": job_id, "cameras_m": built.cameras_m, "obstacles_m": built.obstacles_m,
                  "dimension": built.dimension, "room": _room(built)})


OVERVIEW_ARRAYS = ["truth_m", "estimates_m", "errors_mm", "ess", "cameras_not_seeing", "visible"]
# Served when the result has them (null otherwise): with a smoother, the smoothed errors; with
# truth, the posterior Cramer-Rao bounds; from the geometric check, per frame and marker
# whether the marker's position is determined (two lines of sight crossing widely enough).
OPTIONAL_OVERVIEW_ARRAYS = [
    "smoothed_errors_mm", "pcrb_rmse_mm", "pcrb_smoothed_rmse_mm", "observable",
]


def frame_bins(frames: int, max_frames: int) -> np.ndarray:
    """Start frames of at most ``max_frames`` contiguous bins covering 0..frames-1."""
    if frames <= max_frames:
        return np.arange(frames)
    return np.unique(np.linspace(0, frames, max_frames, endpoint=False).astype(np.int64))


def bin_max(array: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Max over each bin along axis 0 (NaN-aware: a bin of NaN stays NaN)."""
    if starts.size == array.shape[0]:
        return array
    filled = np.where(np.isnan(array), -np.inf, array) if array.dtype.kind == "f" else array
    pooled = np.maximum.reduceat(filled, starts, axis=0)
    return np.where(np.isneginf(pooled), np.nan, pooled) if array.dtype.kind == "f" else pooled


@router.get("/jobs/{job_id}/overview", dependencies=[Read], responses=problems(401, 404, 409, 422))
def overview(
    job_id: JobId,
    db: DbDep,
    max_frames: Annotated[int, Query(ge=10, le=100_000, description="Most frames served.")] = 2000,
) -> Response:
    """What the dashboard draws, in one response and at most ``max_frames`` frames: the
    summary, the scene, and per frame bin (``frames``: each bin's first frame) truth and
    estimates (at the bin's first frame), ESS and visibility (likewise), and the error and
    cameras-not-seeing maxima over the bin (so short spikes and occlusions stay visible).
    The series endpoints and their CSV keep every frame. Positions are (x, y) or (x, y, z)
    (``dimension``); a 3D job also has ``room`` (as ``GET /jobs/{id}/scene``)."""
    services.require_succeeded(db, job_id)
    summary = load_served_summary(db, job_id) or {}
    arrays = load_arrays(db, job_id, OVERVIEW_ARRAYS + OPTIONAL_OVERVIEW_ARRAYS)
    built = build_scene(_run_spec(db, job_id).scene)
    frames = int(arrays["errors_mm"].shape[0])
    starts = frame_bins(frames, max_frames)
    return _json(
        {
            "job_id": job_id,
            "frame_count": frames,
            "frames": starts,
            "summary": summary,
            "cameras_m": built.cameras_m,
            "obstacles_m": built.obstacles_m,
            "dimension": built.dimension,
            "room": _room(built),
            "truth_m": arrays["truth_m"][starts],
            "estimates_m": arrays["estimates_m"][starts],
            "ess": arrays["ess"][starts],
            "visible": arrays["visible"][starts],
            "errors_mm": bin_max(arrays["errors_mm"], starts),
            "cameras_not_seeing": bin_max(arrays["cameras_not_seeing"], starts),
            **{name: _binned_optional(arrays.get(name), name, starts)
               for name in OPTIONAL_OVERVIEW_ARRAYS},
        }
    )


def _binned_optional(array: np.ndarray | None, name: str, starts: np.ndarray) -> Any:
    """Errors and bounds: the bin's maximum; ``observable``: false when any frame of the bin
    is not (so a short unobservable stretch stays visible); None when the result lacks it."""
    if array is None:
        return None
    if name == "observable":
        return ~bin_max(~array.astype(bool), starts)
    return bin_max(array.astype(np.float64), starts)


@router.get("/jobs/{job_id}/cloud", dependencies=[Read], responses=problems(401, 404, 409, 422))
def cloud(
    job_id: JobId,
    db: DbDep,
    frame: Annotated[
        int, Query(ge=0, description="Wanted frame; the nearest sample is served.")
    ] = 0,
) -> Response:
    """The stored particle-cloud sample nearest to ``frame``: `particles_m` (S x M x D)."""
    services.require_succeeded(db, job_id)
    arrays = load_arrays(db, job_id, ["cloud_frames", "cloud_m"])
    if "cloud_frames" not in arrays:
        return _json({"job_id": job_id, "frame": None, "frames": [], "particles_m": []})
    frames = arrays["cloud_frames"].astype(np.int64)
    nearest = int(np.argmin(np.abs(frames - min(frame, int(frames[-1])))))
    return _json(
        {
            "job_id": job_id,
            "frame": int(frames[nearest]),
            "frames": frames,
            "particles_m": arrays["cloud_m"][nearest],
        }
    )


def _figure_response(png_or_svg: bytes, fmt: str, name: str) -> Response:
    return Response(
        png_or_svg,
        media_type=FORMATS[fmt],
        headers={"Content-Disposition": f'inline; filename="{name}.{fmt}"'},
    )


CAMERA_VIEW_ARRAYS = ["truth_m", "estimates_m", "visible", "occluded", "centroids_px"]


def _camera_arrays(db: DbDep, job_id: int, camera: int, frame: int) -> tuple[RunSpec, Arrays]:
    """The run spec and the arrays a camera view needs, the indices checked (422 naming the
    parameter) and the job checked to be a 3D (pinhole) job (422 otherwise)."""
    services.require_succeeded(db, job_id)
    spec = _run_spec(db, job_id)
    built = build_scene(spec.scene)
    if not is_pinhole(built):
        raise ProblemError(422, f"job {job_id} is planar: camera views need pinhole cameras",
                           type_="/problems/not-3d", title="Not a 3D job")
    arrays = load_arrays(db, job_id, CAMERA_VIEW_ARRAYS)
    frames = int(arrays["truth_m"].shape[0])
    for name, value, count in (("camera", camera, built.cameras), ("frame", frame, frames)):
        if value >= count:
            raise ProblemError(422, f"{name} must be in 0..{count - 1}, got {value}",
                               type_="/problems/out-of-range", title="Out of range")
    return spec, arrays


CameraIndex = Annotated[int, Query(ge=0, description="The camera (0-based, C1 is 0).")]
FrameIndex = Annotated[int, Query(ge=0, description="The frame (0-based).")]


@router.get("/jobs/{job_id}/camera_view", dependencies=[Read],
            responses=problems(401, 404, 409, 422))
def camera_view_json(
    job_id: JobId, db: DbDep, camera: CameraIndex = 0, frame: FrameIndex = 0
) -> Response:
    """What one camera of a 3D job saw at one frame, computed server-side with the job's
    pinhole sensor (``figures.views3d.camera_view``): `image_size_px`, `measured_px` (M x [u, v],
    null = not seen), `truth_px` and `estimate_px` (the projections, null behind the camera),
    `seen` and `occluded` (M booleans), `noise_std_px`."""
    spec, arrays = _camera_arrays(db, job_id, camera, frame)
    view = camera_view(build_scene(spec.scene), arrays, camera, frame)
    return _json({"job_id": job_id, **view})


@router.get(
    "/jobs/{job_id}/figures/camera.{fmt}",
    dependencies=[Read],
    responses=FIGURE_RESPONSES,
    response_class=Response,
)
async def camera_figure_route(
    job_id: JobId, fmt: FigureFormat, db: DbDep, camera: CameraIndex = 0, frame: FrameIndex = 0
) -> Response:
    """A 3D job's camera view as a report figure (``figures.run_figures.camera_figure``)."""

    def draw() -> bytes:
        spec, arrays = _camera_arrays(db, job_id, camera, frame)
        summary = load_run_summary(db, job_id)
        if summary is None:
            raise ProblemError(409, f"job {job_id} has no stored result",
                               type_="/problems/no-result")
        return render(camera_figure(spec, arrays, summary, camera, frame), fmt)

    return _figure_response(await run_in_threadpool(draw), fmt,
                            f"job-{job_id}-camera-{camera}-frame-{frame}")


@router.get(
    "/jobs/{job_id}/figures/repair.{fmt}",
    dependencies=[Read],
    responses=FIGURE_RESPONSES,
    response_class=Response,
)
async def repair_figure_route(
    job_id: JobId,
    fmt: FigureFormat,
    db: DbDep,
    marker: Annotated[str | None, Query(description="The marker's label (default: the one "
                                        "with the most filled samples).")] = None,
) -> Response:
    """A finished repair job's figure of one marker (``figures.repair_figure``): x, y, z in
    mm against time, measured samples, filled ones with their 95 % band, the rest shaded. 422
    naming `marker` for an unknown label or a job that is not a repair job."""

    def draw() -> tuple[bytes, str]:
        services.require_succeeded(db, job_id)
        stored = load_summary(db, job_id)
        if stored is None or not is_repair_summary(stored):
            raise ProblemError(422, f"job {job_id} is not a repair job: marker applies to "
                               "repair jobs only", type_="/problems/not-repair",
                               title="Not a repair job")
        summary = RepairSummary.model_validate(stored)
        arrays = load_arrays(db, job_id, REPAIR_ARRAY_NAMES)
        filled = arrays["filled"].astype(bool)
        label = marker if marker is not None else summary.labels[int(np.argmax(filled.sum(0)))]
        if label not in summary.labels:
            raise ProblemError(422, f"marker must be one of the job's labels "
                               f"{summary.labels}, got {label!r}",
                               type_="/problems/unknown-label", title="Unknown marker")
        m = summary.labels.index(label)
        figure = repair_figure(
            label, summary.rate_hz, arrays["positions_m"][:, m].astype(float),
            arrays["std_mm"][:, m].astype(float) / 1000, filled[:, m],
            title=f"job {job_id}, {summary.method} repair")
        return render(figure, fmt), label

    png_or_svg, label = await run_in_threadpool(draw)
    safe = "".join(c if (c.isascii() and c.isalnum()) or c in "-_" else "_" for c in label)
    return _figure_response(png_or_svg, fmt, f"job-{job_id}-repair-{safe}")


@router.get(
    "/jobs/{job_id}/figures/{name}.{fmt}",
    dependencies=[Read],
    responses=FIGURE_RESPONSES,
    response_class=Response,
)
async def job_figure(
    job_id: JobId,
    name: Literal["scene", "trajectories", "errors", "chronogram", "ess"],
    fmt: FigureFormat,
    db: DbDep,
) -> Response:
    """A report figure of a finished job (matplotlib, PNG or SVG)."""

    def draw() -> bytes:
        services.require_succeeded(db, job_id)
        summary = load_run_summary(db, job_id)
        if summary is None:  # succeeded implies a result (same transaction)
            raise ProblemError(409, f"job {job_id} has no stored result",
                               type_="/problems/no-result")
        arrays = load_arrays(
            db,
            job_id,
            ["truth_m", "estimates_m", "errors_mm", "cameras_not_seeing", "visible", "ess",
             "observable"],
        )
        return render(RUN_FIGURES[name](_run_spec(db, job_id), arrays, summary), fmt)

    return _figure_response(await run_in_threadpool(draw), fmt, f"job-{job_id}-{name}")


STUDY_METRICS = {
    "erm": ("mean_error_mm", "ERM (mm)"),
    "runtime": ("runtime_s", "run time (s)"),
}
"""The study figure's metrics besides P(error <= r): ``p{r}`` (p5, p20, p100) for each radius
of the batch's runs (``study_metric``)."""
STUDY_METRIC_PATTERN = r"^(erm|runtime|p[0-9]+(\.[0-9]+)?)$"


def study_metric(metric: str) -> tuple[str, str]:
    """(table field, label) of a study metric: ``STUDY_METRICS``, or ``p{r}`` ->
    ('p_within_{r}mm', 'P(error <= r mm)')."""
    if metric in STUDY_METRICS:
        return STUDY_METRICS[metric]
    radius = metric[1:]
    return f"p_within_{radius}mm", f"P(error <= {radius} mm)"


@router.get(
    "/batches/{batch_id}/figures/study.{fmt}",
    dependencies=[Read],
    responses=FIGURE_RESPONSES,
    response_class=Response,
)
async def batch_figure(
    batch_id: BatchId,
    fmt: FigureFormat,
    db: DbDep,
    metric: Annotated[str, Query(
        pattern=STUDY_METRIC_PATTERN, description="erm, runtime, or p{r}: P(error <= r mm) "
        "for a radius r of the batch's runs (p100; 3D runs: p5, p20, p100)."
    )] = "erm",
) -> Response:
    """The study curve: a metric (mean +- std over repeats) against the first swept parameter."""

    def draw() -> bytes:
        batch, _, table, _ = services.batch_state(db, batch_id)
        if not table:
            raise ProblemError(
                409,
                f"batch {batch_id} has no finished table yet",
                type_="/problems/not-finished",
                title="Not finished",
            )
        parameter = next(iter(batch.sweep), "point")
        values = [row["params"].get(parameter, row["point"]) for row in table]
        field, label = study_metric(metric)
        if field.startswith("p_within_") and not any(
            f"{field}_mean" in m for r in table for m in r["markers"]
        ):
            raise ProblemError(422, f"metric {metric}: the batch's runs have no {field} (their "
                               "radii_mm)", type_="/problems/invalid-request",
                               title="Invalid request")
        if field == "runtime_s":
            lines = {
                "run time": (
                    [r["runtime_s_mean"] for r in table],
                    [r["runtime_s_std"] for r in table],
                )
            }
        else:
            count = max((len(r["markers"]) for r in table), default=0)
            lines = {
                f"M{m + 1}": (
                    [
                        r["markers"][m].get(f"{field}_mean") if m < len(r["markers"]) else None
                        for r in table
                    ],
                    [
                        r["markers"][m].get(f"{field}_std") if m < len(r["markers"]) else None
                        for r in table
                    ],
                )
                for m in range(count)
            }
        title = f"Batch {batch_id}: {label} against {parameter}"
        thesis = (reference_values(parameter, field, values)  # the thesis' planar scenes only
                  if services.on_thesis_presets(batch.base, batch.sweep) else None)
        reference = None if thesis is None else Reference(
            f"thesis table {thesis[0].table} ({thesis[0].conditions})", thesis[1])
        return render(study_figure(parameter, values, lines, label, title, reference), fmt)

    return _figure_response(await run_in_threadpool(draw), fmt, f"batch-{batch_id}-study")
