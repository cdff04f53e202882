"""Estimators behind one interface (``engine.filters.base.Filter``), by spec name."""

from engine.filters.base import Filter, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.extended import ekf, iekf
from engine.filters.grid import grid_on_mocap
from engine.filters.kalman import kf
from engine.filters.particle import bootstrap, regularized, sis
from engine.filters.rigid import rigid
from engine.filters.unscented import ukf

FILTERS: dict[str, Filter] = {
    "bootstrap": bootstrap,
    "sis": sis,
    "regularized": regularized,
    "rigid": rigid,
    "kf": kf,
    "ekf": ekf,
    "iekf": iekf,
    "ukf": ukf,
    "grid": grid_on_mocap,
}

__all__ = ["FILTERS", "Filter", "FilterHooks", "FilterOutput", "TrackingProblem"]
