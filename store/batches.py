"""Batches: a base job body, a sweep over dotted field paths, and repeats with distinct seeds."""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SweepJob:
    """One job of a batch: its sweep point, repeat index and full job body."""

    point: int
    params: dict[str, Any]
    repeat: int
    body: dict[str, Any]


def set_path(body: dict[str, Any], path: str, value: Any) -> None:
    """Set ``body["a"]["b"] = value`` for ``path == "a.b"``, creating objects on the way."""
    keys = path.split(".")
    target = body
    for key in keys[:-1]:
        child = target.get(key)
        if not isinstance(child, dict):
            child = {}
            target[key] = child
        target = child
    target[keys[-1]] = value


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


def sweep_points(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of the sweep's values, in key order (one dict per point)."""
    keys = list(sweep)
    return [dict(zip(keys, values, strict=True))
            for values in itertools.product(*(sweep[k] for k in keys))]


def expand(
    base: dict[str, Any], sweep: Mapping[str, Sequence[Any]], repeats: int
) -> list[SweepJob]:
    """Every job of the batch. Repeat ``r`` uses seed ``base.seed + r`` (or the swept seed
    + r): distinct seeds across repeats, the same seeds at every sweep point (common random
    numbers across the sweep)."""
    base_seed = base.get("seed", 0)
    jobs = []
    for point, params in enumerate(sweep_points(sweep)):
        for repeat in range(repeats):
            body = copy.deepcopy(base)
            for path, value in params.items():
                set_path(body, path, value)
            # Repeat r adds r to the seed, swept or not: repeats are never the same run.
            seed = params.get("seed", base_seed)
            body["seed"] = seed + repeat if isinstance(seed, int) else seed
            jobs.append(SweepJob(point, params, repeat, body))
    return jobs


def _mean_std(values: list[float | None]) -> tuple[float | None, float | None]:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return None, None
    mean = sum(finite) / len(finite)
    if len(finite) < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in finite) / (len(finite) - 1)
    return mean, math.sqrt(var)


def aggregate(
    points: list[dict[str, Any]],
    jobs: list[tuple[int, str, dict[str, Any] | None]],
) -> list[dict[str, Any]]:
    """One row per sweep point: its parameters, job counts, and per marker the mean and
    (sample) std across repeats of ``mean_error_mm`` (ERM) and every ``p_within_*`` field, and
    of ``runtime_s``. ``jobs`` is ``(sweep_point, status, summary or None)``."""
    rows = []
    for index, params in enumerate(points):
        mine = [(status, summary) for point, status, summary in jobs if point == index]
        summaries = [s for status, s in mine if status == "succeeded" and s is not None]
        row: dict[str, Any] = {
            "point": index, "params": params, "jobs": len(mine), "succeeded": len(summaries),
        }
        row["runtime_s_mean"], row["runtime_s_std"] = _mean_std(
            [s.get("runtime_s") for s in summaries])
        markers: list[dict[str, Any]] = []
        if summaries:
            fields = ["mean_error_mm", *sorted(
                k for k in summaries[0]["markers"][0] if k.startswith("p_within_"))]
            for m, first in enumerate(summaries[0]["markers"]):
                entry: dict[str, Any] = {"marker": first["marker"]}
                for name in fields:
                    values = [s["markers"][m].get(name) if m < len(s["markers"]) else None
                              for s in summaries]
                    entry[f"{name}_mean"], entry[f"{name}_std"] = _mean_std(values)
                markers.append(entry)
        row["markers"] = markers
        rows.append(row)
    return rows
