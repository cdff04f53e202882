"""Estimators behind one interface (``engine.filters.base.Filter``), by spec name."""

from engine.filters.base import Filter, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.particle import bootstrap, regularized, sis
from engine.filters.rigid import rigid

FILTERS: dict[str, Filter] = {
    "bootstrap": bootstrap,
    "sis": sis,
    "regularized": regularized,
    "rigid": rigid,
}

__all__ = ["FILTERS", "Filter", "FilterHooks", "FilterOutput", "TrackingProblem"]
