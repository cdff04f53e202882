"""/studies/reference: the thesis' own numbers (engine.thesis_reference), read-only."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from api.deps import Read
from api.responses import problems
from engine.thesis_reference import SOURCE, THESIS_TABLES, ThesisTable

router = APIRouter(prefix="/studies", tags=["studies"])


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
