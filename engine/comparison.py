"""The thesis' Kalman-versus-particle-filter comparison on the MOCAP presets (chapter 2, 4.2).

Every (preset, method) pair is run end to end with ``engine.run`` for ``repeats`` seeds
(seed, seed + 1, ...): the same seed gives every method the same measurements. One row per
preset, method and marker, plus a row ``marker = "all"`` averaging the markers, with the mean
and std over repeats of:

- ``mean_error_mm`` (ERM), ``max_error_mm``, ``p_within_100mm`` (fraction of frames within
  100 mm of the truth),
- ``lost_frames``: frames whose error exceeds ``LOST_MM`` (a diverged filter shows up here and
  in the ERM, never as an exception),
- ``degenerate_frames`` (flagged updates) and ``filter_runtime_s`` (the filter's wall time;
  identical across the rows of one run).

On a 3D preset the first rows are the reference ``REFERENCE_3D``, ``triangulate`` with
``gap_fill`` "spline" (the commercial systems' per-frame reconstruction and default gap fill:
issue 13, "triangulate + spline is a row in every comparison"); planar presets have no
triangulation and compare ``COMPARE_METHODS`` only (``compare_rows``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from engine.run import run
from engine.spec import RunSpec, method_fields
from engine.sweeps import mean_std

COMPARE_PRESETS = ("seed-cube", "corridor-5-cams", "corridor-7-cams")
COMPARE_METHODS = ("ekf", "ukf", "bootstrap")
REFERENCE_3D: tuple[str, dict[str, Any]] = (
    "triangulate + spline", {"method": "triangulate", "gap_fill": "spline"}
)
"""The reference row of a comparison on a 3D preset: (label, filter fields)."""
LOST_MM = 1000.0
COMPARE_POINTS: list[tuple[str, dict[str, Any]]] = [
    (f"{preset} {method}", {"scene": {"preset": preset}, "filter.method": method})
    for preset in COMPARE_PRESETS
    for method in COMPARE_METHODS
]
"""The same comparison as sweep points ('seed-cube ekf', overrides) for ``engine.studies``."""
_MEASURES = ("mean_error_mm", "max_error_mm", "p_within_100mm", "lost_frames",
             "degenerate_frames", "filter_runtime_s")


def preset_dimension(preset: str) -> int:
    """2 or 3: the dimension of ``preset``'s scene."""
    return RunSpec.model_validate({"scene": {"preset": preset}}).scene.dimension


def compare_rows(
    preset: str, methods: tuple[str, ...] = COMPARE_METHODS
) -> list[tuple[str, dict[str, Any]]]:
    """(label, filter fields) of the comparison's rows on ``preset``: ``REFERENCE_3D`` first on
    a 3D preset, then each of ``methods`` (label = method)."""
    rows = [(method, {"method": method}) for method in methods]
    return [REFERENCE_3D, *rows] if preset_dimension(preset) == 3 else rows


def _run_measures(spec: RunSpec) -> dict[str, np.ndarray]:
    """Per-marker measures ``(M,)`` of one run."""
    result = run(spec)
    rows = result.summary["markers"]
    errors = result.arrays["errors_mm"]

    def column(name: str) -> np.ndarray:
        return np.array([np.nan if r[name] is None else r[name] for r in rows], dtype=float)

    return {
        "mean_error_mm": column("mean_error_mm"),
        "max_error_mm": column("max_error_mm"),
        "p_within_100mm": column("p_within_100mm"),
        "lost_frames": np.sum(np.nan_to_num(errors, nan=0.0) > LOST_MM, axis=0).astype(float),
        "degenerate_frames": column("degenerate_frames"),
        "filter_runtime_s": np.full(len(rows), result.summary["filter_runtime_s"]),
    }


def compare_study(
    repeats: int = 3,
    seed: int = 0,
    particles: int = 5000,
    *,
    presets: tuple[str, ...] = COMPARE_PRESETS,
    methods: tuple[str, ...] = COMPARE_METHODS,
    frames: int | None = None,
    filter_overrides: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """The comparison table (list of row dicts); ``frames`` shortens the presets (tests),
    ``filter_overrides`` are extra FilterSpec fields for every method (e.g. a prior offset;
    each method gets those it takes, and ``particles`` only where it takes it),
    ``progress(runs_done, runs)`` is called after every run. The rows of a preset are
    ``compare_rows``: on a 3D preset the reference ``triangulate + spline`` first (its
    ``method`` column is that label)."""
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    table: list[dict[str, Any]] = []
    plan = [(preset, compare_rows(preset, methods)) for preset in presets]
    total, done = sum(len(rows) for _, rows in plan) * repeats, 0
    for preset, rows in plan:
        scene: dict[str, Any] = {"preset": preset}
        if frames is not None:
            scene["frames"] = frames
        for method, fields in rows:
            runs = []
            for r in range(repeats):
                spec = RunSpec.model_validate({
                    "scene": scene,
                    "filter": method_fields({**(filter_overrides or {}), **fields,
                                             "particles": particles}),
                    "seed": seed + r,
                })
                runs.append(_run_measures(spec))
                done += 1
                if progress is not None:
                    progress(done, total)
            stacked = {name: np.stack([m[name] for m in runs]) for name in _MEASURES}  # (R, M)
            markers = stacked["mean_error_mm"].shape[1]
            for marker in [*range(markers), None]:
                row: dict[str, Any] = {
                    "preset": preset, "method": method,
                    "marker": "all" if marker is None else marker + 1,
                    "repeats": repeats, "particles": particles if method in ("bootstrap", "sis")
                    else None,
                }
                for name, values in stacked.items():
                    per_repeat = values.mean(axis=1) if marker is None else values[:, marker]
                    row[name], row[f"{name}_std"] = mean_std(per_repeat.tolist())
                table.append(row)
    return table


def format_comparison(table: list[dict[str, Any]]) -> str:
    """The rows averaged over markers (``marker == "all"``) as text."""
    width = max([10, *(len(row["method"]) for row in table)])  # planar: 10
    lines = [f"{'preset':<16} {'method':<{width}} {'ERM mm':>16} {'P(<=100mm)':>14} "
             f"{'max mm':>10} {'lost':>6} {'degen':>6} {'time s':>8}"]
    def std(row: dict[str, Any], name: str, spec: str) -> str:
        value = row[f"{name}_std"]  # None for a single repeat (no sample std)
        return "-".ljust(int(spec[1:].split(".")[0])) if value is None else format(value, spec)

    for row in table:
        if row["marker"] != "all":
            continue
        lines.append(
            f"{row['preset']:<16} {row['method']:<{width}} "
            f"{row['mean_error_mm']:8.1f} ± {std(row, 'mean_error_mm', '<5.1f')} "
            f"{row['p_within_100mm']:7.3f} ± {std(row, 'p_within_100mm', '<4.3f')} "
            f"{row['max_error_mm']:10.1f} {row['lost_frames']:6.1f} "
            f"{row['degenerate_frames']:6.1f} {row['filter_runtime_s']:8.3f}"
        )
    return "\n".join(lines)
