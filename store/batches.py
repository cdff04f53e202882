"""Batches: a base job body, a sweep over dotted field paths, and repeats with distinct seeds.

The sweep itself (the dotted-path setter, the cartesian product, the repeats' seeds) and the
aggregation across repeats (``mean_std``: mean and sample std, n - 1) are the engine's
(``engine.sweeps``), shared with ``python -m engine study``; this module adds what only the
service needs: the sweep key rules, point indices and the batch table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from engine.summary import MarkerStats, RunSummary, flat_name
from engine.sweeps import SweepJob, expand, mean_std, set_path, sweep_points

__all__ = [
    "SweepJob", "aggregate", "expand", "point_indices", "set_path", "sweep_key_problem",
    "sweep_points",
]


def sweep_key_problem(key: str, keys: Sequence[str]) -> tuple[str, str] | None:
    """Why ``key`` cannot be a sweep key among ``keys`` (``(rule, message)``), or None. A key
    is a dotted path of field names; it must not reach inside ``seed`` (a number, set per
    repeat) nor overlap another key (one would silently overwrite the other)."""
    names = key.split(".")
    if not all(names) or any(not char.isprintable() for char in key):
        return ("sweep_path", 'a sweep key is a dotted path of field names, such as '
                '"filter.particles" (no empty names, no control characters)')
    if names[0] == "seed" and len(names) > 1:
        return ("sweep_path", "seed is a number: sweep \"seed\" itself")
    for other in keys:
        if other != key and key.startswith(other + "."):
            return ("sweep_overlap", f'overlaps the sweep key "{other}", which replaces it')
    return None


def point_indices(sweep: Mapping[str, Sequence[Any]], point: int) -> dict[str, int]:
    """Which value of each key sweep point ``point`` takes (the order of ``sweep_points``)."""
    indices: dict[str, int] = {}
    for key in reversed(list(sweep)):
        point, indices[key] = divmod(point, len(sweep[key]))
    return indices


def _columns(stats: MarkerStats, radii_mm: list[float]) -> dict[str, float | None]:
    """A marker's batch-table values: ERM and P(error <= r) per radius (flat names)."""
    return {"mean_error_mm": stats.mean_error_mm} | {
        flat_name("p_within", r): stats.p_within.get(r) for r in radii_mm}


def aggregate(
    points: list[dict[str, Any]],
    jobs: list[tuple[int, str, RunSummary | None]],
) -> list[dict[str, Any]]:
    """One row per sweep point: its parameters, job counts, and per marker the mean and
    (sample) std across repeats of ``mean_error_mm`` (ERM) and every ``p_within_{r}mm``, and
    of ``runtime_s``. ``jobs`` is ``(sweep_point, status, summary or None)``."""
    rows = []
    for index, params in enumerate(points):
        mine = [(status, summary) for point, status, summary in jobs if point == index]
        summaries = [s for status, s in mine if status == "succeeded" and s is not None]
        row: dict[str, Any] = {
            "point": index, "params": params, "jobs": len(mine), "succeeded": len(summaries),
        }
        row["runtime_s_mean"], row["runtime_s_std"] = mean_std(
            [s.runtime_s for s in summaries])
        markers: list[dict[str, Any]] = []
        if summaries:
            radii = sorted(summaries[0].markers[0].p_within, key=lambda r: flat_name("p_within", r))
            for m, first in enumerate(summaries[0].markers):
                entry: dict[str, Any] = {"marker": first.marker}
                values = [_columns(s.markers[m], radii) if m < len(s.markers) else {}
                          for s in summaries]
                for name in _columns(first, radii):
                    entry[f"{name}_mean"], entry[f"{name}_std"] = mean_std(
                        [v.get(name) for v in values])
                markers.append(entry)
        row["markers"] = markers
        rows.append(row)
    return rows
