"""/studies: the engine's study definitions (engine.studies.STUDIES, the only ones), a study
run as a batch, and the thesis' own numbers (engine.thesis_reference), keyed by study name."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from api import services
from api.bodies import JsonBodyRoute
from api.deps import DbDep, Read, SettingsDep, Write
from api.problems import FieldError, ProblemError
from api.responses import problems
from api.schemas import BatchAccepted, BatchBody, JobBody, Label
from engine.errors import SpecError
from engine.spec import Integer
from engine.studies import DEFAULT_PRESET, STUDIES, NotASweepError, Study, study_on_preset
from engine.thesis_reference import SOURCE, THESIS_TABLES, ThesisTable

router = APIRouter(prefix="/studies", tags=["studies"], route_class=JsonBodyRoute)

LISTING_BASE: dict[str, Any] = {"scene": {"preset": DEFAULT_PRESET}}
"""The base ``GET /studies`` shows each study's sweep on (a batch uses the caller's base)."""


class StudyOut(BaseModel):
    """A study as ``engine.studies`` defines it, and the batch it runs as."""

    name: str = Field(description="python -m engine study NAME; POST /studies/NAME/batches.")
    parameter: str = Field(description="The swept quantity (the CLI table's column).")
    description: str
    default_repeats: int
    labels: list[Any] = Field(description="Each sweep point's label, in the sweep's order.")
    sweep: dict[str, list[Any]] = Field(description=(
        "Dotted path -> values (their cartesian product, last key fastest, is the points), "
        "shown on the base {\"scene\": {\"preset\": \"seed-cube\"}}; an object value "
        "(the beyond study's filter) is the base's object with the point's fields set."))
    fixed: dict[str, Any] = Field(description="Dotted paths every point sets to one value.")
    sets: list[str] = Field(description=(
        "Every dotted path the study sets: a base's value there is replaced, its other "
        "fields stay (the beyond study sets filter.method and filter.smoother, not "
        "filter.particles)."))
    thesis_tables: list[int] = Field(description="The thesis tables of this study "
                                     "(GET /studies/reference).")


class StudyList(BaseModel):
    """Every study of the engine's registry."""

    studies: list[StudyOut]


class StudyBatchBody(BaseModel):
    """A study run as a batch on a base job."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{
            "base": {"scene": {"preset": "seed-cube", "frames": 40},
                     "filter": {"method": "bootstrap", "particles": 200}, "seed": 0},
            "repeats": 2,
        }]},
    )

    name: Label | None = Field(None, description="The batch's label; default 'study NAME'.")
    base: JobBody = Field(
        default_factory=lambda: JobBody.model_validate(LISTING_BASE),
        description="The job every point starts from (default seed-cube); the study sets its "
        "paths on it.")
    repeats: Integer | None = Field(None, ge=1, le=1000, description=(
        "Runs per point, seeds base.seed + r; default the study's default_repeats."))


def _study_out(study: Study) -> StudyOut:
    sweep = study.as_sweep(LISTING_BASE)
    return StudyOut(
        name=study.name, parameter=study.parameter, description=study.description,
        default_repeats=study.default_repeats, labels=sweep.labels, sweep=sweep.sweep,
        fixed=sweep.fixed, sets=study.paths(),
        thesis_tables=[t.table for t in THESIS_TABLES if t.study == study.name],
    )


@router.get("", response_model=StudyList, dependencies=[Read], responses=problems(401))
def studies() -> StudyList:
    """The engine's studies (`engine.studies.STUDIES`, their only definition): what each
    sweeps, the values it fixes, its points' labels and its thesis tables."""
    return StudyList(studies=[_study_out(study) for study in STUDIES.values()])


StudyName = Annotated[str, Path(max_length=100, description="A study name (GET /studies).")]


def _on_base_preset(study: Study, base: dict[str, Any]) -> Study:
    """``study`` on the base's ``scene.preset`` as ``python -m engine study NAME --preset P``
    runs it (``engine.studies.study_on_preset``: particles, noise and compare on any preset,
    3D ones too); a 422 naming ``base.scene.preset`` for a study that sweeps presets of its own
    (obstacles, cameras, beyond: the base's preset would be silently replaced) or an unknown
    preset. A base without a preset, or on seed-cube, runs the study as it is."""
    scene = base.get("scene")
    preset = scene.get("preset") if isinstance(scene, dict) else None
    if not isinstance(preset, str):
        return study
    try:
        return study_on_preset(study, preset)
    except SpecError as error:
        message = error.message
    except ValidationError as error:
        message = str(error.errors()[0]["msg"])
    raise ProblemError(422, f"base.scene.preset: {message}", type_="/problems/invalid-request",
                       title="Invalid request", errors=[FieldError(
                           field="base.scene.preset", pointer="#/base/scene/preset",
                           rule="study_preset", message=message)])


@router.post("/{name}/batches", status_code=202, response_model=BatchAccepted,
             dependencies=[Write], responses=problems(401, 404, 413, 422))
def run_as_batch(name: StudyName, body: StudyBatchBody, response: Response, db: DbDep,
                 settings: SettingsDep) -> BatchAccepted:
    """Queue study NAME as a batch on `base` (`Study.as_sweep`): the batch's `base` is yours
    with the study's fixed paths set, its `sweep` the study's, `repeats` x points jobs, as
    `POST /batches` with that body (the same validation, the same table at `GET
    /batches/{id}`, the same numbers as `python -m engine study NAME`). A base on another
    preset than seed-cube runs particles, noise and compare there (as `study NAME --preset`:
    compare on a 3D preset with triangulate + spline first); the other studies sweep presets
    of their own: a 422 naming `base.scene.preset`."""
    study = STUDIES.get(name)
    if study is None:
        raise ProblemError(404, f"no study {name!r}; the studies are {', '.join(STUDIES)}",
                           type_="/problems/not-found")
    base = body.base.model_dump(mode="json", exclude_none=True)
    study = _on_base_preset(study, base)
    try:
        sweep = study.as_sweep(base)
    except NotASweepError as error:
        raise ProblemError(422, str(error), type_="/problems/invalid-request",
                           title="Invalid request", errors=[FieldError(
                               field="base", pointer="#/base", rule="study_sweep",
                               message=str(error))]) from None
    batch = BatchBody(
        name=body.name or f"study {name}", base=JobBody.model_validate(sweep.base),
        sweep=sweep.sweep,
        repeats=study.default_repeats if body.repeats is None else body.repeats,
    )
    batch_id, count = services.create_batch(db, settings, batch)
    response.headers["Location"] = f"/batches/{batch_id}"
    return BatchAccepted(id=batch_id, job_count=count, url=f"/batches/{batch_id}")


class ReferencePoint(BaseModel):
    """One column of a thesis table."""

    value: float | int | str = Field(description="The swept value (radians, a count, a preset).")
    label: str = Field(description="The value as the thesis writes it (pi/180, 5000).")
    mean_error_mm: list[float] | None = Field(None, description="ERM per marker M1 .. M8.")
    std_error_mm: list[float] | None = Field(None, description="Error std per marker.")
    p_within_100mm: list[float] | None = Field(
        None, description="Fraction of frames within 100 mm, per marker."
    )
    runtime_s: float | None = Field(None, description="The thesis' run time (MATLAB).")


class ReferenceTable(BaseModel):
    """A thesis table as a study against one sweep field."""

    table: int
    study: str = Field(description="The engine study (python -m engine study NAME).")
    parameter: str = Field(description="The sweep field of a batch it compares with.")
    title: str
    conditions: str
    metrics: list[str] = Field(description="Result fields it has numbers for.")
    points: list[ReferencePoint]


class StudyReference(BaseModel):
    """The thesis' tables 2-5."""

    source: str
    tables: list[ReferenceTable]


def _table(table: ThesisTable) -> ReferenceTable:
    return ReferenceTable(
        table=table.table, study=table.study, parameter=table.parameter, title=table.title,
        conditions=table.conditions, metrics=list(table.metrics),
        points=[
            ReferencePoint(
                value=p.value, label=p.label,
                **{k: list(v) for k, v in p.per_marker.items()}, **p.scalar,
            )
            for p in table.points
        ],
    )


@router.get("/reference", response_model=StudyReference, dependencies=[Read],
            responses=problems(401))
def reference() -> StudyReference:
    """The thesis' own numbers for its studies (tables 2-5), to plot a batch against."""
    return StudyReference(source=SOURCE, tables=[_table(t) for t in THESIS_TABLES])
