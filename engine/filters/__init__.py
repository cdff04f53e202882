"""Estimators behind one interface (``engine.filters.base.Filter``), by spec name."""

from engine.filters.base import Filter, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.particle import bootstrap, sis

FILTERS: dict[str, Filter] = {
    "bootstrap": bootstrap,
    "sis": sis,
}

__all__ = ["FILTERS", "Filter", "FilterHooks", "FilterOutput", "TrackingProblem"]
