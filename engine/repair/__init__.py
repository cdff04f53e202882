"""Repairing a capture's gaps (issue #14): the methods, one registry.

``REPAIR_METHODS`` maps a method's name to its ``RepairMethod`` record; every ``repair``
function has the contract ``(positions_m (T, M, 3), rate_hz, clusters, options) ->
RepairResult`` (``engine.repair.result``): clusters are lists of marker indices, [] for none,
None for "auto" (the methods that use clusters, ``rigid`` and ``smoother``, then find them
with ``engine.repair.clusters.detect_clusters``); ``options`` a ``RepairOptions``. The
baselines are in ``baselines``, the default ``smoother``
(the only one with a posterior std) in ``smoother``, rigid-cluster detection in ``clusters``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from engine.geometry import FloatArray
from engine.repair.baselines import Clusters, linear, pattern, pca, rigid, spline
from engine.repair.result import RepairOptions, RepairResult
from engine.repair.smoother import smoother

RepairFunction = Callable[[FloatArray, float, Clusters, RepairOptions], RepairResult]


@dataclass(frozen=True)
class RepairMethod:
    """A repair method: its ``repair`` function, whether it gives a posterior std
    (``has_std``), whether it fills from other markers (``uses_donors``) and one line for
    users."""

    name: str
    repair: RepairFunction
    has_std: bool
    uses_donors: bool
    summary: str


REPAIR_METHODS: dict[str, RepairMethod] = {
    "linear": RepairMethod("linear", linear, False, False, "straight line across the gap"),
    "spline": RepairMethod("spline", spline, False, False, "cubic spline through the samples"),
    "pattern": RepairMethod(
        "pattern", pattern, False, True, "a donor marker's displacement (Nexus pattern fill)"
    ),
    "rigid": RepairMethod(
        "rigid", rigid, False, True, "Kabsch fit of the marker's cluster (Nexus rigid fill)"
    ),
    "pca": RepairMethod(
        "pca", pca, False, True, "distance-weighted PCA (Gloersen & Federolf 2016)"
    ),
    "smoother": RepairMethod(
        "smoother",
        smoother,
        True,
        True,
        "rigid/PCA mean + Matern-3/2 error process, posterior mean and std (default)",
    ),
}
DEFAULT_METHOD = "smoother"

__all__ = [
    "DEFAULT_METHOD",
    "REPAIR_METHODS",
    "RepairMethod",
    "RepairOptions",
    "RepairResult",
]
