"""Request and response bodies. Units are in the field names; times are ISO 8601 UTC."""

from __future__ import annotations

import unicodedata
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    StringConstraints,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, PydanticCustomError

from engine.limits import WORK_UNITS_FORMULA
from engine.repair import DEFAULT_METHOD as DEFAULT_REPAIR_METHOD
from engine.repair import REPAIR_METHODS
from engine.spec import MAX_SEED, FilterSpec, Integer, RunSpec
from engine.summary import RunSummary
from store.models import MAX_ID, JobStatus
from store.recordings import RepairSummary

MAX_LABEL_CHARS = 200


class DocumentedAsFilterSpec:
    """A body's ``filter`` is kept as given (``engine.RunSpec`` validates it with the rest of
    the run, naming the field) and documented as ``engine.FilterSpec``: the union of one
    schema per method."""

    @classmethod
    def __get_pydantic_json_schema__(
        cls, core_schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        return FilterSpec.__get_pydantic_json_schema__(core_schema, handler)


def no_control_characters(value: str) -> str:
    """Free text (names, keys) is one line of printable text: a control character (NUL,
    newline, U+0000-U+001F, U+007F-U+009F) is an error, the same on every database."""
    for index, char in enumerate(value):
        if unicodedata.category(char) == "Cc":
            raise PydanticCustomError(
                "control_characters",
                "control characters are not allowed (U+{code} at position {index})",
                {"code": f"{ord(char):04X}", "index": index},
            )
    return value


Label = Annotated[
    str, StringConstraints(max_length=MAX_LABEL_CHARS), AfterValidator(no_control_characters)]


def known_repair_method(value: str) -> str:
    """A name from ``engine.repair.REPAIR_METHODS``."""
    if value not in REPAIR_METHODS:
        raise PydanticCustomError("unknown_method", "unknown repair method '{value}'; one of "
                                  "{names}", {"value": value, "names": ", ".join(REPAIR_METHODS)})
    return value


class RepairBody(BaseModel):
    """A repair job: fill the gaps of recording ``recording_id`` (``POST /recordings``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"recording_id": 1, "method": "smoother", "clusters": "auto", "max_fill_std_mm": 10}]})

    recording_id: Integer = Field(ge=1, le=MAX_ID, description="The recording to repair.")
    method: Annotated[str, AfterValidator(known_repair_method)] = Field(
        DEFAULT_REPAIR_METHOD, description="One of: " + ", ".join(
            f"`{name}` ({m.summary})" for name, m in REPAIR_METHODS.items()) + ".")
    clusters: Literal["auto"] | list[Annotated[list[Label], Field(min_length=1)]] = Field(
        "auto", description="`auto` (the method chooses each marker's donors from the "
        "constancy of pairwise distances) or lists of marker labels that move together.")
    max_fill_std_mm: float = Field(10.0, gt=0, le=10_000, description=(
        "The smoother leaves a sample missing when its posterior std is above this."))
    max_gap_frames: Integer | None = Field(None, ge=1, description=(
        "Gaps longer than this are not filled (default: no limit)."))


class JobBody(BaseModel):
    """A job: what ``engine.RunSpec`` validates, plus an optional name."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{
            "scene": {"preset": "seed-cube", "frames": 20},
            "filter": {"method": "bootstrap", "particles": 200},
            "seed": 1,
        }]},
    )

    name: Label | None = Field(None, description="A label for people (no control characters).")
    scene: dict[str, Any] | None = Field(None, description=(
        "A full scene (engine SceneSpec: cameras, obstacles, body, motion, frames, "
        "noise_std_rad, ... or a recording), or {\"preset\": NAME, ...overrides} with a name "
        "from GET /presets. Required, except in a repair job."))
    repair: RepairBody | None = Field(None, description=(
        "A repair job instead of a run: fill an uploaded recording's gaps (then give only "
        "`name` and `repair`)."))
    filter: Annotated[dict[str, Any], DocumentedAsFilterSpec] = Field(
        default_factory=dict, description=(
            "engine FilterSpec: the fields of the chosen method (one schema per method, "
            "discriminated by 'method', default 'bootstrap'); a field the method does not "
            "take is a 422 naming it (rule not_used_by_method)."))
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="Seed of every random draw of the run.")
    radii_mm: list[float] | None = Field(
        None, description="Radii of the P(error <= r) metrics; default [100].")
    cloud_every_frames: Integer | None = Field(None, description="Particle-cloud sample period.")
    cloud_particles: Integer | None = Field(None, description="Particles per cloud sample.")
    min_crossing_angle_deg: float | None = Field(
        None, strict=True,
        description=RunSpec.model_fields["min_crossing_angle_deg"].description,
    )

    def run_spec_input(self) -> dict[str, Any]:
        """The part ``engine.RunSpec`` validates (a ``repair`` is left in: RunSpec refuses
        it, so a batch of repair jobs is a 422 naming it)."""
        return self.model_dump(exclude={"name"}, exclude_none=True)


class BatchBody(BaseModel):
    """A sweep: the cartesian product of ``sweep`` values, each run ``repeats`` times."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{
            "base": {"scene": {"preset": "seed-cube", "frames": 20},
                     "filter": {"particles": 100}, "seed": 1},
            "sweep": {"filter.particles": [100, 200]},
            "repeats": 2,
        }]},
    )

    name: Label | None = Field(None, description="A label for people (no control characters).")
    base: JobBody
    sweep: dict[str, list[Any]] = Field(default_factory=dict, description=(
        "Dotted paths into the job body (e.g. 'filter.particles', 'scene.noise_std_rad') and "
        "the values to try."))
    repeats: Integer = Field(1, ge=1, le=1000, description="Runs per point, seeds base.seed + r.")


def iso(epoch_s: float | None) -> datetime | None:
    """Epoch seconds as an aware UTC datetime."""
    return None if epoch_s is None else datetime.fromtimestamp(epoch_s, UTC)


class JobAccepted(BaseModel):
    """The answer to a submission."""

    id: int
    status: JobStatus
    url: str


class JobSummary(BaseModel):
    """A job's state."""

    id: int
    name: str | None
    status: JobStatus
    progress: float = Field(ge=0, le=1, description="Fraction of frames done.")
    attempts: int
    max_attempts: int
    cancel_requested: bool
    error: str | None
    batch_id: int | None
    sweep_point: int | None
    repeat: int | None
    work_units: int = Field(description=WORK_UNITS_FORMULA)
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    updated_at: datetime


class JobOut(JobSummary):
    """A job's state and its full, validated run specification."""

    spec: dict[str, Any]


class JobPage(BaseModel):
    """A page of jobs, newest first."""

    items: list[JobSummary]
    next_cursor: str | None = Field(description="Pass as ?cursor= for the next page.")


class ResultOut(RunSummary):
    """A finished job's summary: the engine's ``RunSummary`` (``engine.summary``: per-marker
    ``MarkerStats`` with flat ``p_within_{r}mm`` / ``posterior_mass_within_{r}mm`` and the
    nested ``smoothed`` object, the checks, runtimes) and the job's id."""

    job_id: int


class RepairResultOut(RepairSummary):
    """A finished repair job's summary (``store.recordings.RepairSummary``) and its id."""

    job_id: int


class MarkerSeries(BaseModel):
    """Per-frame series of one marker (null: no value)."""

    model_config = ConfigDict(extra="allow")

    marker: int


class SeriesOut(BaseModel):
    """Per-marker per-frame series of a finished job. Frames are numbered from 0."""

    job_id: int
    frame_count: int
    marker_count: int
    camera_count: int | None = None
    markers: list[MarkerSeries]


class BatchAccepted(BaseModel):
    """The answer to a batch submission."""

    id: int
    job_count: int
    url: str


class BatchCancelled(BaseModel):
    """The answer to cancelling a batch."""

    id: int
    cancelled: int = Field(description="Queued jobs cancelled now.")
    stopping: int = Field(description="Running jobs asked to stop at their next frame.")
    counts: dict[str, int] = Field(description="Jobs by status afterwards.")


class BatchOut(BaseModel):
    """A batch's progress and its aggregated table over the jobs finished so far."""

    id: int
    name: str | None
    job_count: int
    repeats: int
    sweep: dict[str, list[Any]]
    counts: dict[str, int] = Field(description="Jobs by status.")
    done: bool
    table: list[dict[str, Any]] | None = Field(description=(
        "One row per sweep point over the jobs finished so far (null before the first): "
        "params, jobs, succeeded (so far), runtime_s_mean/std, and per marker mean/std "
        "across repeats of mean_error_mm and each p_within_{r}mm."))
    thesis_reference: bool = Field(description=(
        "Every run is on one of the thesis' planar presets (seed-cube, its variants, the "
        "corridors): only then does the batch page (and its study figure) draw the thesis' "
        "own numbers (GET /studies/reference) over the table."))


class Preset(BaseModel):
    """A named reference scene."""

    name: str
    description: str = Field(description="One line on the scene, as `python -m engine presets` "
                             "prints it (engine.presets.PRESETS).")
    scene: dict[str, Any]


class PresetList(BaseModel):
    """Every preset."""

    presets: list[Preset]


class WriteErrorOut(BaseModel):
    """A database write that failed: ``api`` (the health probe's own write) or a worker id."""

    source: str
    message: str
    at: datetime


class Health(BaseModel):
    """Service health: ``degraded`` (still 200) while the database can be read but refuses
    writes; ``unavailable`` (503) when it cannot be read."""

    status: Literal["ok", "degraded", "unavailable"]
    database: bool
    writable: bool | None = Field(
        None, description="The database took this request's probe write (null: unreachable).")
    write_errors: list[WriteErrorOut] = Field(
        default_factory=list,
        description="The probe's failure, then live workers' latest failed writes.")
    queue_depth: int | None = Field(description="Queued jobs.")
    running: int | None
    workers_seen_last_minute: int | None
