"""The thesis' own numbers (its tables 2-5), so that a study is seen against them.

This is the one place these numbers live: the study figures (``figures.study_figure``), the
dashboard's batch page (through ``GET /studies/reference``) and the README's "Results" tables
quote them from here. Pure data, transcribed from the thesis' text (``../shared/seed/``,
section 4.4): the bootstrap SIR filter with multinomial resampling and the random-walk model,
5000 particles and noise pi/180 unless swept, on a 201-frame cube scene whose camera and obstacle
coordinates the thesis does not give (this project's presets are its reconstruction).

Each table names its study (``engine.studies.STUDIES``: ``noise``, ``particles``, ``cameras``)
and is keyed by that study's sweep field (``scene.noise_std_rad``, ``filter.particles``,
``scene.preset``) and carries, per swept value, the per-marker numbers
(M1 .. M8) under this project's result field names (``mean_error_mm``, ``std_error_mm``,
``p_within_100mm`` as a fraction) or a scalar (``runtime_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from engine.studies import STUDIES

SOURCE = (
    "Magister thesis (2015, Universite Mohamed Khider, Biskra), 'Etude d'un systeme de capture "
    "de mouvement (MOCAP) utilisant le filtrage particulaire', section 4.4, tables 2-5"
)
PER_MARKER_METRICS = ("mean_error_mm", "std_error_mm", "p_within_100mm")
SCALAR_METRICS = ("runtime_s",)


@dataclass(frozen=True)
class ThesisPoint:
    """One column of a thesis table: a swept value and what the thesis measured there."""

    value: float | int | str
    label: str
    per_marker: dict[str, tuple[float, ...]] = field(default_factory=dict)
    scalar: dict[str, float] = field(default_factory=dict)

    def number(self, metric: str) -> tuple[float, ...] | float | None:
        """The per-marker numbers or the scalar for ``metric``; None when not measured."""
        if metric in self.per_marker:
            return self.per_marker[metric]
        return self.scalar.get(metric)


@dataclass(frozen=True)
class ThesisTable:
    """A thesis table as a study: the swept field, the conditions, one point per column."""

    table: int
    study: str
    title: str
    conditions: str
    points: tuple[ThesisPoint, ...]

    @property
    def parameter(self) -> str:
        """The sweep field the table is against: its study's (``engine.studies.STUDIES``, the
        one definition), e.g. ``scene.noise_std_rad`` for the noise study."""
        (key,) = STUDIES[self.study].as_sweep().sweep
        return key

    @property
    def metrics(self) -> tuple[str, ...]:
        """The result fields this table gives numbers for."""
        names = {m for p in self.points for m in (*p.per_marker, *p.scalar)}
        return tuple(m for m in (*PER_MARKER_METRICS, *SCALAR_METRICS) if m in names)

    def point_for(self, value: object) -> ThesisPoint | None:
        """The thesis' column for a swept ``value`` (floats to 1e-9 relative), or None."""
        for point in self.points:
            if isinstance(point.value, str):
                if point.value == value:
                    return point
            elif (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isclose(float(point.value), float(value), rel_tol=1e-9)
            ):
                return point
        return None


def _percent(values: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(round(v / 100.0, 6) for v in values)


def _columns(rows: tuple[tuple[float, ...], ...]) -> list[tuple[float, ...]]:
    """Marker-major rows (as the thesis prints tables 3 and 5) -> one tuple per column."""
    return [tuple(row[j] for row in rows) for j in range(len(rows[0]))]


# Table 2: error against bearing noise, 5000 particles. (The thesis prints M1's std at pi/900
# as "25,97m"; every other entry of that row is in mm, so is this one.)
_TABLE_2 = {
    "pi/90": (
        (278.01, 299.30, 265.59, 279.43, 310.42, 266.57, 282.29, 300.40),
        (157.2, 188.76, 157.46, 160.82, 198.72, 184.82, 199.89, 201.78),
        (17.1, 14.96, 14.90, 12.51, 17.1, 18.51, 18.4, 18.76),
    ),
    "pi/180": (
        (174.65, 163.79, 178.17, 178.96, 177.78, 169.27, 161.74, 182.06),
        (150.15, 99.53, 114.12, 110.32, 107.2, 100.07, 98.47, 117.15),
        (31.21, 29.46, 24.83, 23.89, 23.58, 24.76, 26.76, 24.20),
    ),
    "pi/540": (
        (61.64, 62.28, 64.66, 70.45, 70.15, 61.56, 65.57, 66.14),
        (48.60, 37.79, 40.53, 53.66, 52.11, 46.15, 49.99, 50.21),
        (78.52, 83.89, 80.78, 70.88, 71.23, 79.67, 75.17, 74.86),
    ),
    "pi/900": (
        (38.84, 41.74, 38.37, 43.01, 42.97, 39.27, 40.37, 42.06),
        (25.97, 43.18, 28.98, 26.06, 37.01, 24.62, 27.30, 32.65),
        (99.06, 90.99, 98.30, 98.54, 92.51, 99.31, 98.54, 96.16),
    ),
}
_NOISE_DENOMINATORS = {"pi/90": 90, "pi/180": 180, "pi/540": 540, "pi/900": 900}

# Tables 3 and 4: error and run time against the particle count, noise pi/180.
_PARTICLES = (100, 500, 1000, 5000, 10000, 50000)
_TABLE_3_ROWS = (  # ERM1 .. ERM8 (mm), one column per particle count
    (333.57, 319.87, 240.59, 174.65, 184.24, 175.65),
    (317.5, 303.19, 251.77, 163.79, 168.53, 169.38),
    (458.54, 333.69, 231.14, 178.17, 161.64, 171.05),
    (397.95, 344.28, 250.82, 178.96, 169.88, 168.40),
    (367.83, 310.07, 217.75, 177.78, 169.87, 160.07),
    (350.85, 302.33, 215.06, 169.27, 176.86, 163.30),
    (373.12, 329.13, 249.63, 161.74, 163.35, 163.68),
    (318.0, 299.45, 235.38, 182.06, 170.24, 157.75),
)
_TABLE_4_RUNTIME_S = (20.74, 22.85, 25.50, 44.62, 71.26, 278.51)  # MATLAB, the thesis' PC

# Table 5: error against the number of cameras, 5000 particles, noise pi/180. The thesis' 5-
# and 6-camera scenes break its 2-camera hypothesis and the 7-camera one holds it, as this
# project's corridor presets do (seed-cube-6/7-cams hold it throughout): its columns are
# compared with corridor-5/6/7-cams.
_TABLE_5_ROWS = (  # M1 .. M8 (mm), columns 5, 6, 7 cameras
    (250.38, 107.93, 77.42),
    (256.45, 135.66, 76.77),
    (470.25, 87.95, 73.02),
    (367.04, 89.31, 71.83),
    (462.26, 312.59, 96.97),
    (508.50, 278.35, 84.05),
    (330.64, 189.21, 84.08),
    (373.04, 233.43, 78.50),
)
_CAMERA_PRESETS = ("corridor-5-cams", "corridor-6-cams", "corridor-7-cams")

THESIS_TABLES: tuple[ThesisTable, ...] = (
    ThesisTable(
        table=2,
        study="noise",
        title="thesis table 2: error and P(<= 100 mm) against bearing noise",
        conditions="bootstrap, multinomial, random walk 0.1 m, 5000 particles",
        points=tuple(
            ThesisPoint(
                value=math.pi / _NOISE_DENOMINATORS[label],
                label=label,
                per_marker={
                    "mean_error_mm": erm,
                    "std_error_mm": std,
                    "p_within_100mm": _percent(p),
                },
            )
            for label, (erm, std, p) in _TABLE_2.items()
        ),
    ),
    ThesisTable(
        table=3,
        study="particles",
        title="thesis table 3: error against the particle count",
        conditions="bootstrap, multinomial, random walk 0.1 m, noise pi/180",
        points=tuple(
            ThesisPoint(value=n, label=str(n), per_marker={"mean_error_mm": erm})
            for n, erm in zip(_PARTICLES, _columns(_TABLE_3_ROWS), strict=True)
        ),
    ),
    ThesisTable(
        table=4,
        study="particles",
        title="thesis table 4: run time against the particle count (MATLAB)",
        conditions="bootstrap, noise pi/180, 201 frames, the thesis' MATLAB on its PC",
        points=tuple(
            ThesisPoint(value=n, label=str(n), scalar={"runtime_s": t})
            for n, t in zip(_PARTICLES, _TABLE_4_RUNTIME_S, strict=True)
        ),
    ),
    ThesisTable(
        table=5,
        study="cameras",
        title="thesis table 5: error against the number of cameras",
        conditions="bootstrap, 5000 particles, pi/180; 5/6/7 cameras as corridor-5/6/7-cams",
        points=tuple(
            ThesisPoint(value=preset, label=preset, per_marker={"mean_error_mm": erm})
            for preset, erm in zip(_CAMERA_PRESETS, _columns(_TABLE_5_ROWS), strict=True)
        ),
    ),
)


def reference_values(
    parameter: str, metric: str, values: list[object]
) -> tuple[ThesisTable, list[tuple[float, ...] | float | None]] | None:
    """The thesis table for a sweep of ``parameter`` and its numbers for ``metric`` at each of
    ``values`` (None where it has none); None when no swept value is in the thesis."""
    table = reference_for(parameter, metric)
    if table is None:
        return None
    points = [table.point_for(v) for v in values]
    numbers = [None if p is None else p.number(metric) for p in points]
    return (table, numbers) if any(n is not None for n in numbers) else None


def reference_for(parameter: str, metric: str) -> ThesisTable | None:
    """The thesis table with numbers for ``metric`` against the sweep field ``parameter``."""
    for table in THESIS_TABLES:
        if table.parameter == parameter and metric in table.metrics:
            return table
    return None
