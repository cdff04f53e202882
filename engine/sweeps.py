"""Sweeps: dotted-path overrides of a run spec, their cartesian product, repeats, and the one
aggregation across repeats.

This is the single definition of each of these for the engine's studies (``engine.studies``,
``python -m engine study``) and the service's batches (``store.batches``, ``POST /batches``):

- ``set_path`` is the one dotted-path setter (``"filter.particles"`` sets
  ``spec["filter"]["particles"]``, creating objects on the way and replacing a non-object);
  ``apply_overrides`` applies several to a copy.
- ``expand`` turns a base, a sweep (dotted path -> values, their cartesian product in key
  order) and a repeat count into every run: repeat ``r`` uses seed ``base.seed + r`` (or the
  swept seed + r), so repeats differ and every point sees the same seeds. A point that sets
  the filter's method (``filter.method``, or the ``filter`` object) runs with the base
  filter's fields that method takes (``engine.spec.method_fields``): a base shared across
  methods (``particles`` for a bootstrap and an EKF) is not an error.
- ``mean_std`` is the one aggregation across repeats: the mean and the **sample** standard
  deviation (``n - 1`` in the denominator, ``numpy.std(ddof=1)``) of the finite values; the std
  is None with fewer than two finite values (a single run has no spread to estimate).

Pure Python and numpy: no clock, no randomness.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine.spec import method_fields, scene_dimension

Overrides = dict[str, Any]
"""Dotted path -> value, e.g. ``{"filter.particles": 100, "scene.noise_std_rad": 0.01}``."""


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep: its point (index in ``sweep_points`` order), that point's values,
    the repeat index and the full spec (job body)."""

    point: int
    params: dict[str, Any]
    repeat: int
    body: dict[str, Any]


def set_path(body: dict[str, Any], path: str, value: Any) -> None:
    """Set ``body["a"]["b"] = value`` for ``path == "a.b"`` in place, creating objects on the
    way (a non-object on the way is replaced by a new object)."""
    keys = path.split(".")
    target = body
    for key in keys[:-1]:
        child = target.get(key)
        if not isinstance(child, dict):
            child = {}
            target[key] = child
        target = child
    target[keys[-1]] = value


def apply_overrides(base: Mapping[str, Any], overrides: Overrides) -> dict[str, Any]:
    """A deep copy of ``base`` with every dotted path of ``overrides`` set (``set_path``), in
    order; ``base`` is left untouched."""
    spec = copy.deepcopy(dict(base))
    for path, value in overrides.items():
        set_path(spec, path, copy.deepcopy(value))
    return spec


def sweep_points(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of the sweep's values, in key order (the last key varies
    fastest), one dict per point."""
    keys = list(sweep)
    return [dict(zip(keys, values, strict=True))
            for values in itertools.product(*(sweep[k] for k in keys))]


def expand(
    base: Mapping[str, Any], sweep: Mapping[str, Sequence[Any]], repeats: int
) -> list[SweepJob]:
    """Every run of the sweep, point by point, repeat by repeat. Repeat ``r`` uses seed
    ``base.seed + r`` (or the swept seed + r): distinct seeds across repeats, the same seeds
    at every sweep point (common random numbers across the sweep)."""
    base_seed = base.get("seed", 0)
    jobs = []
    for point, params in enumerate(sweep_points(sweep)):
        for repeat in range(repeats):
            body = apply_overrides(base, params)
            _drop_base_fields_of_other_methods(body, params)
            # Repeat r adds r to the seed, swept or not: repeats are never the same run.
            seed = params.get("seed", base_seed)
            body["seed"] = seed + repeat if isinstance(seed, int) else seed
            jobs.append(SweepJob(point, params, repeat, body))
    return jobs


def _drop_base_fields_of_other_methods(body: dict[str, Any], params: Mapping[str, Any]) -> None:
    """When the point ``params`` sets the filter's method: drop from ``body["filter"]`` the
    fields that came from the base and that method does not take. A field the point itself
    sets stays (and is an error if the method does not take it)."""
    filt, point_filter = body.get("filter"), params.get("filter")
    if not isinstance(filt, dict) or not (
        "filter.method" in params or isinstance(point_filter, dict)
    ):
        return
    given = {path.split(".", 1)[1] for path in params if path.startswith("filter.")}
    if isinstance(point_filter, dict):
        given |= set(point_filter)
    taken = method_fields(filt, scene_dimension(body.get("scene")))  # 3D rigid: no particles
    body["filter"] = {key: value for key, value in filt.items() if key in taken or key in given}


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """The mean and the sample std (``n - 1``) across repeats of the finite values (None and
    NaN / inf are left out: a run without that number); ``(None, None)`` when none is finite,
    std None when only one is."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return None, None
    mean = float(np.mean(finite))
    if len(finite) < 2:
        return mean, None
    return mean, float(np.std(finite, ddof=1))
