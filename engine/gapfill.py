"""The gap-filling benchmark: artificial gaps cut into a capture's complete segments, filled by
every repair method, scored against the samples that were cut.

For each gap length ``L = round(gap_s * rate_hz)`` frames, ``repeats`` gaps are drawn (a
``numpy.random.Generator`` seeded with ``seed``): a marker and a start such that the marker is
measured in all of ``[start - margin, start + L + margin)`` (``margin``: 0.1 s of samples, at
least 2 frames, so that every gap has measured samples on both sides), drawn uniformly among
all such (marker, start) pairs. One gap at a time is cut from the capture (its real gaps stay
as they are), and every method fills that gap only (``RepairOptions.targets``), on the same
gaps. With ``e_t`` the fill's error at a cut sample,

- error of a gap = mean over its samples of ``|e_t|`` (Euclidean, mm); per method and gap
  length, the mean and the 90th percentile of the gap errors, and the filled fraction;
- for a method with a posterior std (the smoother), **coverage** = the fraction of cut samples
  and axes k with ``|e_tk| <= 1.96 s_tk`` (a calibrated 95 % interval covers 95 %) and
  **sharpness** = median ``std_m`` over the cut samples / the per-axis RMS error
  ``sqrt(mean e_tk^2)`` (1 for a calibrated Gaussian with a constant std; at most 2 is the
  target).

The smoother's threshold ``max_fill_std_m`` is lifted here (every method fills every cut
sample, so that the errors compare on the same samples). The clusters (None: found once by
``detect_clusters``) are given to every method; rows are also broken down by the size of the
marker's cluster ("cluster of 4", ..., "no cluster").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine.geometry import FloatArray
from engine.repair import REPAIR_METHODS, RepairOptions
from engine.repair.clusters import resolve_clusters
from engine.repair.gaps import visible

DEFAULT_GAP_S = (0.1, 0.25, 0.5, 1.0, 2.0)
DEFAULT_REPEATS = 20
Z95 = 1.959963984540054


@dataclass(frozen=True)
class CutGap:
    """Frames ``[start, start + length)`` of ``marker`` cut from the capture."""

    marker: int
    start: int
    length: int


def draw_gaps(
    positions_m: FloatArray, length: int, repeats: int, rng: np.random.Generator, margin: int
) -> list[CutGap]:
    """``repeats`` gaps of ``length`` frames in complete segments (module docstring), distinct
    while there are enough candidates; [] when no segment is long enough."""
    seen = visible(positions_m)
    frames, markers = seen.shape
    span = length + 2 * margin
    if span > frames:
        return []
    # window sums: the marker is measured in all of [s - margin, s + length + margin)
    counts = np.cumsum(np.vstack([np.zeros((1, markers)), seen]), axis=0)
    full = (counts[span:] - counts[:-span]) == span  # (frames - span + 1, M)
    starts, marks = np.nonzero(full)
    if starts.size == 0:
        return []
    pick = rng.choice(starts.size, size=repeats, replace=starts.size < repeats)
    return [CutGap(int(marks[i]), int(starts[i]) + margin, length) for i in pick]


def _group_of(clusters: Sequence[Sequence[int]] | None, marker: int) -> str:
    for cluster in clusters or ():
        if marker in cluster:
            return f"cluster of {len(cluster)}"
    return "no cluster"


def gapfill_study(
    positions_m: FloatArray,
    rate_hz: float,
    gap_s: Sequence[float] = DEFAULT_GAP_S,
    repeats: int = DEFAULT_REPEATS,
    seed: int = 0,
    methods: Sequence[str] | None = None,
    clusters: Sequence[Sequence[int]] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """The benchmark of the module docstring: one row per gap length, method and group
    (``"all"`` first) with ``gap_s``, ``gap_frames``, ``method``, ``group``, ``gaps``,
    ``mean_mm``, ``p90_mm``, ``filled_fraction`` and, for a method with a std,
    ``coverage_95``, ``median_std_mm``, ``rms_error_mm``, ``sharpness`` (else None). A gap
    length without a complete segment long enough gives rows with ``gaps`` 0."""
    positions = np.asarray(positions_m, dtype=float)
    clusters = resolve_clusters(positions, clusters)  # once, not for every cut gap
    names = list(methods or REPAIR_METHODS)
    rng = np.random.default_rng(seed)
    margin = max(2, round(0.1 * rate_hz))
    drawn = [
        (g, draw_gaps(positions, max(1, round(g * rate_hz)), repeats, rng, margin)) for g in gap_s
    ]
    total = sum(len(gaps) for _, gaps in drawn) * len(names)
    done = 0
    rows: list[dict[str, Any]] = []
    for g, gaps in drawn:
        # per method: list of (group, gap error mm, errors (L, 3), std_axes (L, 3) or None)
        scored: dict[str, list[tuple[str, float, FloatArray, FloatArray | None]]] = {
            n: [] for n in names
        }
        for gap in gaps:
            cut = positions.copy()
            rows_slice = slice(gap.start, gap.start + gap.length)
            cut[rows_slice, gap.marker] = np.nan
            targets = np.zeros(cut.shape[:2], dtype=bool)
            targets[rows_slice, gap.marker] = True
            options = RepairOptions(max_fill_std_m=math.inf, targets=targets)
            for name in names:
                result = REPAIR_METHODS[name].repair(cut, rate_hz, clusters, options)
                errors = (
                    result.positions_m[rows_slice, gap.marker] - positions[rows_slice, gap.marker]
                )
                norms = np.linalg.norm(errors, axis=-1)
                ok = np.isfinite(norms)
                error_mm = float(norms[ok].mean() * 1000) if ok.any() else math.nan
                std = None
                if REPAIR_METHODS[name].has_std and result.std_axes_m is not None:
                    std = result.std_axes_m[rows_slice, gap.marker]
                scored[name].append((_group_of(clusters, gap.marker), error_mm, errors, std))
                done += 1
                if progress is not None:
                    progress(done, total)
        groups = ["all"]
        if clusters:
            groups += sorted({grp for n in names for grp, *_ in scored[n]})
        for name in names:
            for group in groups:
                items = [s for s in scored[name] if group in ("all", s[0])]
                rows.append(_row(g, max(1, round(g * rate_hz)), name, group, items))
    return rows


def _row(
    gap_s: float,
    gap_frames: int,
    method: str,
    group: str,
    items: list[tuple[str, float, FloatArray, FloatArray | None]],
) -> dict[str, Any]:
    gap_errors = np.array([e for _, e, _, _ in items if math.isfinite(e)])
    row: dict[str, Any] = {
        "gap_s": gap_s,
        "gap_frames": gap_frames,
        "method": method,
        "group": group,
        "gaps": len(items),
        "mean_mm": float(gap_errors.mean()) if gap_errors.size else None,
        "p90_mm": float(np.percentile(gap_errors, 90)) if gap_errors.size else None,
        "filled_fraction": None,
        "coverage_95": None,
        "median_std_mm": None,
        "rms_error_mm": None,
        "sharpness": None,
    }
    if not items:
        return row
    errors = np.concatenate([err for _, _, err, _ in items])
    row["filled_fraction"] = float(np.isfinite(errors).all(axis=-1).mean())
    stds = [s for *_, s in items if s is not None]
    if len(stds) == len(items):
        std = np.concatenate(stds)
        ok = np.isfinite(errors).all(axis=-1) & np.isfinite(std).all(axis=-1)
        e, s = errors[ok], std[ok]
        if e.size:
            rms = float(np.sqrt(np.mean(e**2)))
            median_std = float(np.median(np.sqrt(np.mean(s**2, axis=-1))))
            row["coverage_95"] = float(np.mean(np.abs(e) <= Z95 * s))
            row["median_std_mm"] = median_std * 1000
            row["rms_error_mm"] = rms * 1000
            row["sharpness"] = median_std / rms if rms > 0 else None
    return row
