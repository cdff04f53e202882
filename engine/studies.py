"""The thesis' chapter-4 studies: error against noise, particle count, obstacles and cameras.

A study is a list of sweep points (a label and the dotted-path overrides it applies to a base
run). ``STUDIES`` is the only definition of each: ``Study.as_sweep(base)`` turns it into the
``{base, sweep}`` of a batch, and both ``run_study`` (the CLI) and the service run exactly the
jobs ``engine.sweeps.expand`` makes of it, each point ``repeats`` times with seeds ``seed,
seed + 1, ...``. A row gives, per marker, the mean and sample std (n - 1,
``engine.sweeps.mean_std``, as the service's batch tables) across repeats of its ERM, max
error, P(error <= 100 mm), RMSE, the PCRB on the RMSE and the ratio RMSE / PCRB (with the
smoothed counterparts when the runs smoothed), and the filter's (and smoother's) wall time,
and both 2-camera checks: the thesis' count check (``hypothesis_holds``, every marker seen by
>= 2 cameras) and the geometric one (``observable_holds``, two lines of sight crossing at >=
``min_crossing_angle_deg``), each with the most violating frames of a repeat. The PCRB is
computed under the filter's per-marker motion model: on the presets' smooth paths it is a
reference curve, not a strict lower bound.
Every run's spec is validated (and checked runnable) before the first run starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from engine.comparison import COMPARE_POINTS, compare_rows
from engine.errors import SpecError
from engine.run import check_runnable, run
from engine.spec import RunSpec
from engine.summary import MarkerStats, RunSummary, flat_name
from engine.sweeps import (
    Overrides,
    SweepJob,
    _drop_base_fields_of_other_methods,
    apply_overrides,
    expand,
    mean_std,
    sweep_points,
)

Progress = Callable[[int, int], None]
DEFAULT_PRESET = "seed-cube"  # the thesis' scene: the base every study starts from


class NotASweepError(ValueError):
    """A study whose points are not the cartesian product of values at dotted paths."""


@dataclass(frozen=True)
class StudySweep:
    """A study as a batch: the ``base`` run (the caller's, with the study's constant
    overrides set), the ``sweep`` (dotted path -> values; their cartesian product in key order
    is the study's points, in order), the constant overrides themselves (``fixed``) and each
    point's ``labels`` (as the CLI tables print them)."""

    base: dict[str, Any]
    sweep: dict[str, list[Any]]
    fixed: Overrides
    labels: list[Any]

    def jobs(self, repeats: int) -> list[SweepJob]:
        """Every run, point by point (``engine.sweeps.expand``: seeds base.seed + r)."""
        return expand(self.base, self.sweep, repeats)


@dataclass(frozen=True)
class Study:
    """A named sweep: ``parameter`` is the swept quantity (the CLI table's column), ``points``
    its (label, overrides) with overrides as dotted paths (an object value stands for its
    fields: ``{"scene": {"preset": p}}`` is ``{"scene.preset": p}``, the base's other scene
    fields stay). This registry is the only definition of a study: the CLI runs it, the
    service runs it as a batch (``as_sweep``), ``GET /studies`` serves it."""

    name: str
    parameter: str
    points: list[tuple[Any, Overrides]]
    description: str
    default_repeats: int = 1

    def paths(self) -> list[str]:
        """Every dotted path some point sets, in order of appearance (a base's value there is
        replaced; its other fields stay)."""
        return list(dict.fromkeys(k for _, o in self.points for k in _flatten(o)))

    def as_sweep(self, base: dict[str, Any] | None = None) -> StudySweep:
        """The study as ``{base, sweep}`` of a batch, on ``base`` (default: seed-cube): the
        paths every point sets to one value move into the base, the others become the sweep.
        A path that some points leave unset (and the base too), or paths under one object
        that do not vary independently (a method with its smoother), are swept together at
        their parent object (the base's object with the point's fields set).
        NotASweepError when the points are no cartesian product even so."""
        base = default_base() if base is None else base
        flats = [_flatten(overrides) for _, overrides in self.points]
        specs = [_point_spec(base, flat) for flat in flats]
        keys = _complete_keys(flats, base)
        while True:
            values = {key: [_get_path(spec, key) for spec in specs] for key in keys}
            fixed = {k: v[0] for k, v in values.items() if all(x == v[0] for x in v)}
            sweep = {key: [v for i, v in enumerate(column) if v not in column[:i]]
                     for key, column in values.items() if key not in fixed}
            wanted = [{k: values[k][i] for k in sweep} for i in range(len(specs))]
            if sweep_points(sweep) == wanted:
                return StudySweep(apply_overrides(base, fixed), sweep, fixed,
                                  [label for label, _ in self.points])
            nested = [k for k in sweep if "." in k]
            if not nested:
                raise NotASweepError(
                    f"study {self.name}: its points are not the cartesian product of "
                    f"{', '.join(sweep) or 'no path'} in order"
                )
            keys = _lift(keys, nested[-1].rsplit(".", 1)[0])


def default_base(particles: int = 5000, seed: int = 0,
                 preset: str = DEFAULT_PRESET) -> dict[str, Any]:
    """The base run of a study: ``preset`` (default seed-cube), ``particles`` particles,
    ``seed``."""
    return {"scene": {"preset": preset}, "filter": {"particles": particles}, "seed": seed}


PRESET_STUDIES = ("particles", "noise", "compare")
"""The studies that run on any preset (``study_on_preset``); the others name their own."""


def study_on_preset(study: Study, preset: str) -> Study:
    """``study`` on ``preset`` instead of seed-cube (run it with ``default_base(preset=...)``):
    ``particles`` sweeps the same counts; ``noise`` the bearing noise ``NOISE_LEVELS_RAD`` of
    a planar preset or, on a 3D one, every camera's centroid noise ``NOISE_LEVELS_PX``
    (``scene.cameras`` with ``noise_std_px`` set: the 3D presets give each camera its own);
    ``compare`` runs ``engine.comparison.compare_rows`` on the preset (``COMPARE_METHODS``,
    on a 3D preset after the reference triangulate + spline). SpecError for the
    other studies (they sweep presets of their own) and for an unknown preset."""
    if preset == DEFAULT_PRESET and study.name in STUDIES:
        return study
    if study.name not in PRESET_STUDIES:
        raise SpecError("scene.preset", f"study {study.name} runs on its own presets; "
                        f"{', '.join(PRESET_STUDIES)} take a preset")
    scene = RunSpec.model_validate({"scene": {"preset": preset}}).scene
    where = f"{preset}, "
    if study.name == "particles":
        return Study(study.name, study.parameter, study.points,
                     where + study.description.split(", ", 1)[1])
    if study.name == "compare":  # on a 3D preset triangulate + spline first (the reference)
        rows = compare_rows(preset)
        points: list[tuple[Any, Overrides]] = [
            (f"{preset} {label}", {f"filter.{k}": v for k, v in fields.items()})
            for label, fields in rows
        ]
        return Study(study.name, study.parameter, points,
                     where + f"{', '.join(label for label, _ in rows)} (engine.comparison)")
    if scene.dimension == 2:
        return Study(study.name, study.parameter, study.points,
                     where + study.description.split(", ", 1)[1])
    cameras = [camera.model_dump() for camera in scene.cameras]
    points = [(label, {"scene.cameras": [{**camera, "noise_std_px": value}
                                         for camera in cameras]})
              for label, value in NOISE_LEVELS_PX.items()]
    return Study(study.name, "noise_std_px", points,
                 where + "every camera's centroid noise 0.1 .. 3 px")


def _point_spec(base: dict[str, Any], flat: Overrides) -> dict[str, Any]:
    """``base`` with a point's overrides, less the base's filter fields that the point's method
    does not take (``engine.sweeps``): a filter swept as one object (a point that sets a field
    the others leave out, e.g. triangulate's ``gap_fill``) then carries none of them."""
    spec = apply_overrides(base, flat)
    _drop_base_fields_of_other_methods(spec, flat)
    return spec


def _flatten(overrides: Overrides, prefix: str = "") -> Overrides:
    """Object values as their dotted leaves: {"scene": {"preset": p}} -> {"scene.preset": p}."""
    flat: Overrides = {}
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, path + "."))
        else:
            flat[path] = value
    return flat


def _complete_keys(flats: list[Overrides], base: dict[str, Any]) -> list[str]:
    """The dotted paths to sweep, in order of appearance. A point that leaves a path unset
    takes the base's value there; where the base has none either, the path is replaced by
    its parent (repeatedly), so that every point has a value at every path."""
    keys = list(dict.fromkeys(k for flat in flats for k in flat))
    while True:
        partial = next((k for k in keys if not _has_path(base, k)
                        and not all(_covers(flat, k) for flat in flats)), None)
        if partial is None:
            return keys
        if "." not in partial:
            raise NotASweepError(f"{partial} is set by some points only")
        keys = _lift(keys, partial.rsplit(".", 1)[0])


def _lift(keys: list[str], parent: str) -> list[str]:
    """``keys`` with every path inside ``parent`` replaced by ``parent`` (at the first one)."""
    inside = [k == parent or k.startswith(parent + ".") for k in keys]
    first = inside.index(True)
    return [parent if i == first else k for i, k in enumerate(keys) if i == first or not inside[i]]


def _covers(flat: Overrides, key: str) -> bool:
    """Whether a point's overrides set ``key`` or something inside it."""
    return any(k == key or k.startswith(key + ".") for k in flat)


def _has_path(spec: dict[str, Any], path: str) -> bool:
    node: Any = spec
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            return False
        node = node[key]
    return True


def _get_path(spec: dict[str, Any], path: str) -> Any:
    node: Any = spec
    for key in path.split("."):
        node = node.get(key) if isinstance(node, dict) else None
    return node


def _point_specs(study: Study, base: dict[str, Any], seed: int) -> list[dict[str, Any]]:
    """Each point's first run (seed ``seed``), as the batch would run it."""
    return [job.body for job in study.as_sweep({**base, "seed": seed}).jobs(1)]


def check_study(
    study: Study,
    *,
    repeats: int | None = None,
    particles: int = 5000,
    seed: int = 0,
    base: dict[str, Any] | None = None,
) -> None:
    """ValidationError or SpecError unless every run of the study is valid and runnable
    (``check_runnable``). The repeats of a point differ only in their seed, so its first and
    last repeats stand for all: cheap whatever ``repeats``."""
    repeats = study.default_repeats if repeats is None else repeats
    if repeats < 1:
        raise SpecError("repeats", "expected an integer >= 1")
    base = base or default_base(particles)
    for spec in _point_specs(study, base, seed):
        check_runnable(RunSpec.model_validate(spec))
        last = seed + repeats - 1
        try:
            RunSpec.model_validate({**spec, "seed": last})
        except ValidationError as error:  # only the seed differs from the first repeat
            raise SpecError(
                "seed", f"the last repeat's seed + repeats - 1 = {last}: {error.errors()[0]['msg']}"
            ) from None


def run_study(
    study: Study,
    *,
    repeats: int | None = None,
    particles: int = 5000,
    seed: int = 0,
    base: dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Run every point ``repeats`` times; one row per point with means and stds across repeats.
    Every run is checked (``check_study``) before the first one starts."""
    check_study(study, repeats=repeats, particles=particles, seed=seed, base=base)
    repeats = study.default_repeats if repeats is None else repeats
    base = base or default_base(particles)
    sweep = study.as_sweep({**base, "seed": seed})
    jobs = sweep.jobs(repeats)
    summaries: list[list[RunSummary]] = [[] for _ in sweep.labels]
    for done, job in enumerate(jobs, start=1):
        summaries[job.point].append(run(RunSpec.model_validate(job.body)).run_summary)
        if progress is not None:
            progress(done, len(jobs))
    return [_aggregate(study, label, s) for label, s in zip(sweep.labels, summaries, strict=True)]


def _filtered_columns(row: MarkerStats, radii: list[float]) -> dict[str, float | int | None]:
    """A study table's per-marker columns of a run's filtered estimates (``p_within_{r}mm``
    per radius of ``radii``, the runs' ``radii_mm``: planar 100 mm, 3D 5, 20 and 100 mm)."""
    return {
        "mean_error_mm": row.mean_error_mm,
        "max_error_mm": row.max_error_mm,
        **{flat_name("p_within", r): row.p_within_at(r) for r in radii},
        "rmse_mm": row.rmse_mm,
        "pcrb_rmse_mm": row.pcrb_rmse_mm,
        "unobservable_frames": row.unobservable_frames,
    }


def _smoothed_marker_columns(
    row: MarkerStats, radii: list[float]
) -> dict[str, float | int | None]:
    """The same for the smoothed estimates (``row.smoothed``; None where it has none)."""
    smoothed = row.smoothed
    return {
        "smoothed_mean_error_mm": None if smoothed is None else smoothed.mean_error_mm,
        "smoothed_max_error_mm": None if smoothed is None else smoothed.max_error_mm,
        **{flat_name("smoothed_p_within", r): (None if smoothed is None else
                                                smoothed.p_within_at(r)) for r in radii},
        "smoothed_rmse_mm": None if smoothed is None else smoothed.rmse_mm,
        "smoothed_pcrb_rmse_mm": row.smoothed_pcrb_rmse_mm,
    }


def _ratio(numerator: float | int | None, denominator: float | int | None) -> float | None:
    if numerator is None or denominator is None or not denominator > 0:
        return None
    return numerator / denominator


def _marker_entry(summaries: list[RunSummary], m: int, smoothed: bool) -> dict[str, Any]:
    """Means and stds across repeats of one marker's fields; the RMSE / PCRB ratio is taken
    per run (each run's truth has its own bound) and then averaged."""
    entry: dict[str, Any] = {"marker": m + 1}
    radii = summaries[0].radii_mm
    rows = [
        _filtered_columns(s.markers[m], radii)
        | (_smoothed_marker_columns(s.markers[m], radii) if smoothed else {})
        for s in summaries
    ]
    for key in rows[0]:
        entry[key], entry[f"{key}_std"] = mean_std([r[key] for r in rows])
    ratios = [("rmse_pcrb_ratio", "rmse_mm", "pcrb_rmse_mm")]
    if smoothed:
        ratios.append(("smoothed_rmse_pcrb_ratio", "smoothed_rmse_mm", "smoothed_pcrb_rmse_mm"))
    for name, num, den in ratios:
        entry[name], entry[f"{name}_std"] = mean_std(
            [_ratio(r[num], r[den]) for r in rows]
        )
    return entry


def _aggregate(study: Study, value: Any, summaries: list[RunSummary]) -> dict[str, Any]:
    smoothed = any(s.smoother_ran for s in summaries)
    markers = [
        _marker_entry(summaries, m, smoothed) for m in range(len(summaries[0].markers))
    ]
    runtime, runtime_std = mean_std([s.filter_runtime_s for s in summaries])
    columns = value if isinstance(value, dict) else {study.parameter: value}
    label = " ".join(str(v) for v in columns.values())
    erms = [m["mean_error_mm"] for m in markers if m["mean_error_mm"] is not None]
    minima = {  # min over markers of P(<= r), per radius of the runs
        f"min_{key}": min((m[key] for m in markers if m[key] is not None), default=None)
        for key in (flat_name("p_within", r) for r in summaries[0].radii_mm)
    }
    maxima = [m["max_error_mm"] for m in markers if m["max_error_mm"] is not None]
    return {
        "study": study.name,
        study.parameter: label,
        **columns,
        "repeats": len(summaries),
        "worst_mean_error_mm": max(erms, default=None),
        "average_mean_error_mm": float(np.mean(erms)) if erms else None,
        **minima,
        "max_error_mm": max(maxima, default=None),
        "markers": markers,
        "hypothesis_holds": all(s.hypothesis_holds for s in summaries),
        "hypothesis_violation_frames": max(len(s.hypothesis_violations) for s in summaries),
        "observable_holds": all(s.observable_holds for s in summaries),
        "observability_violation_frames": max(
            len(s.observability_violations or []) for s in summaries
        ),
        "filter_runtime_s": runtime,
        "filter_runtime_s_std": runtime_std,
        "max_rmse_pcrb_ratio": max(
            (m["rmse_pcrb_ratio"] for m in markers if m["rmse_pcrb_ratio"] is not None),
            default=None,
        ),
        **(_smoothed_columns(summaries, markers) if smoothed else {}),
    }


def _smoothed_columns(
    summaries: list[RunSummary], markers: list[dict[str, Any]]
) -> dict[str, Any]:
    """Row-level smoothed columns: worst ERM, mean ERM, min P(<= r) per radius, max error,
    ratio."""

    def values(key: str) -> list[float]:
        return [m[key] for m in markers if m[key] is not None]

    runtime, runtime_std = mean_std([s.smoother_runtime_s for s in summaries])
    erms = values("smoothed_mean_error_mm")
    return {
        "smoother": summaries[0].smoother,
        "worst_smoothed_mean_error_mm": max(erms, default=None),
        "average_smoothed_mean_error_mm": float(np.mean(erms)) if erms else None,
        **{f"min_{key}": min(values(key), default=None)
           for key in (flat_name("smoothed_p_within", r) for r in summaries[0].radii_mm)},
        "smoothed_max_error_mm": max(values("smoothed_max_error_mm"), default=None),
        "max_smoothed_rmse_pcrb_ratio": max(values("smoothed_rmse_pcrb_ratio"), default=None),
        "smoother_runtime_s": runtime,
        "smoother_runtime_s_std": runtime_std,
    }


NOISE_LEVELS_RAD = {
    "pi/90": math.pi / 90,
    "pi/180": math.pi / 180,
    "pi/540": math.pi / 540,
    "pi/900": math.pi / 900,
}
NOISE_LEVELS_PX = {"0.1": 0.1, "0.3": 0.3, "1": 1.0, "3": 3.0}
"""The centroid noise levels of the noise study on a 3D preset (px; the presets' is 0.3)."""
PARTICLE_COUNTS = [100, 500, 1000, 5000, 10000, 50000]

BEYOND_METHODS: dict[str, Overrides] = {
    "bootstrap": {"filter.method": "bootstrap", "filter.smoother": "ffbsi"},
    "regularized": {"filter.method": "regularized", "filter.smoother": "ffbsi"},
    "bootstrap-cv": {
        "filter.method": "bootstrap",
        "filter.motion_model": "constant_velocity",
        "filter.smoother": "ffbsi",
    },
    "rigid": {"filter.method": "rigid", "filter.smoother": "fixed_lag"},
    "rigid-ffbsi": {"filter.method": "rigid", "filter.smoother": "ffbsi"},
}
"""Each method runs with a smoother: its filtered columns are those of the filter alone (the
smoother never changes them), the smoothed columns sit beside them."""
BEYOND_PRESETS = ["seed-cube", "corridor-5-cams", "corridor-6-cams", "corridor-7-cams"]


def _beyond_points() -> list[tuple[Any, Overrides]]:
    points: list[tuple[Any, Overrides]] = []
    for preset in BEYOND_PRESETS:
        for noise_label in ("pi/180", "pi/540"):
            for method, overrides in BEYOND_METHODS.items():
                scene = {"preset": preset, "noise_std_rad": NOISE_LEVELS_RAD[noise_label]}
                points.append(
                    (
                        {"preset": preset, "noise_std_rad": noise_label, "method": method},
                        {"scene": scene, **overrides},
                    )
                )
    return points


STUDIES: dict[str, Study] = {
    "noise": Study(
        "noise",
        "noise_std_rad",
        [(label, {"scene.noise_std_rad": v}) for label, v in NOISE_LEVELS_RAD.items()],
        "seed-cube, bearing noise pi/90 .. pi/900 (thesis table 2)",
    ),
    "particles": Study(
        "particles",
        "particles",
        [(n, {"filter.particles": n}) for n in PARTICLE_COUNTS],
        "seed-cube, 100 .. 50000 particles, with wall time (thesis tables 3 and 4)",
    ),
    "obstacles": Study(
        "obstacles",
        "obstacles",
        [
            (k, {"scene.preset": p, "scene.noise_std_rad": math.pi / 540})
            for k, p in [
                (1, "seed-cube-1-obstacle"),
                (2, "seed-cube-2-obstacles"),
                (3, "seed-cube"),
            ]
        ],
        "1, 2, 3 obstacles at noise pi/540 (thesis section 4.4.3)",
    ),
    "cameras": Study(
        "cameras",
        "preset",
        [
            (p, {"scene": {"preset": p}})
            for p in [
                "seed-cube",
                "seed-cube-6-cams",
                "seed-cube-7-cams",
                "corridor-5-cams",
                "corridor-6-cams",
                "corridor-7-cams",
            ]
        ],
        "5, 6, 7 cameras around the obstacles and the corridor (thesis table 5)",
    ),
    "beyond": Study(
        "beyond",
        "case",
        _beyond_points(),
        "the thesis' bootstrap against the regularised, constant-velocity and rigid-body "
        "filters, on seed-cube and the corridors, at noise pi/180 and pi/540; filtered and "
        "smoothed (FFBSi, fixed-lag for rigid), RMSE next to the PCRB (random-walk reference)",
        default_repeats=5,
    ),
    "compare": Study(
        "compare",
        "run",
        COMPARE_POINTS,
        "EKF, UKF and bootstrap on seed-cube, corridor-5-cams and corridor-7-cams "
        "(thesis 2.4.2; engine.comparison.compare_study adds lost and degenerate frames)",
    ),
}
