"""Estimators behind one interface (``engine.filters.base.Filter``), by spec name.

``FILTERS`` maps a method name to its record (``FilterMethod``): the filter itself (calling the
record runs it), how it builds its particle clouds or its Gaussian update (what the smoothers
re-use, so the smoothed forward pass is the filter), its capabilities (``engine.methods``: the
motion models and smoothers it supports), the largest state a smoother would record, and
whether it runs on a scene. The smoothers and the run ask the record, never the method's name.

Adding a filter: its capabilities in ``engine.methods.CAPABILITIES`` and one record here, e.g.
a per-marker particle filter that resamples when ESS < N / 4::

    def quarter_clouds(problem, spec, rng):
        return [MarkerClouds(problem, spec, rng, 0.25)]

    "quarter": FilterMethod(
        "quarter", lambda p, s, r, h: run_clouds(quarter_clouds(p, s, r), p, h),
        clouds=quarter_clouds,
    ),

``tests/engine/test_filters_contract.py`` then runs it on a tiny scene with every motion model
and smoother it declares and checks that the others are refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from engine.errors import SpecError
from engine.filters.base import Cloud, Filter, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.extended import ekf, ekf_update, iekf, iekf_update
from engine.filters.gaussian import UpdateBuilder
from engine.filters.grid import grid_on_mocap, reject_grid_on_mocap
from engine.filters.kalman import kf, kf_update
from engine.filters.particle import (
    bootstrap,
    bootstrap_clouds,
    regularized,
    regularized_clouds,
    sis,
    sis_clouds,
)
from engine.filters.rigid import (
    check_rigid_scene,
    rigid,
    rigid_clouds,
    rigid_history_dim,
    rigid_output,
)
from engine.filters.rigid3d import rigid3d_filter, rigid3d_pass, smooth_pass
from engine.filters.triangulation import triangulate_filter
from engine.filters.unscented import ukf, ukf_update
from engine.geometry import FloatArray
from engine.methods import CAPABILITIES, MethodCapabilities
from engine.motion_models import motion_model_of
from engine.spec import FilterSpec

CloudBuilder = Callable[[TrackingProblem, FilterSpec, np.random.Generator], list[Cloud]]
SmoothedArrays = tuple[FloatArray, FloatArray, dict[str, object]]
"""Smoothed means ``(T, M, D)``, covariances ``(T, M, D, D)`` and the smoother's info."""
OwnRts = Callable[
    [TrackingProblem, FilterSpec, np.random.Generator, FilterHooks],
    tuple[FilterOutput, Callable[[], SmoothedArrays]],
]
"""A method's own RTS: its forward pass, and the smoother to run after it (timed apart)."""
"""How a particle method builds its clouds, drawing from the Generator as its filter does."""


def _unchanged(output: FilterOutput, clouds: list[Cloud]) -> FilterOutput:
    return output


def _any_scene(spec: FilterSpec, markers: int) -> None:
    return None


def _reject_mocap(spec: FilterSpec, markers: int) -> None:
    reject_grid_on_mocap()


def _motion_state_dim(
    spec: FilterSpec, markers: int, frame_period_s: float, dimension: int = 2
) -> int:
    return motion_model_of(spec, frame_period_s, dimension).state_dim


@dataclass(frozen=True)
class FilterMethod:
    """One estimator: ``record(problem, spec, rng, hooks) -> FilterOutput`` runs it.

    ``clouds`` (particle methods) or ``update`` (Kalman family) is how its filter is built;
    ``finish(output, clouds)`` completes a particle method's output from its clouds (the rigid
    filter's consistency trace and summary); ``check_scene(spec, markers)`` raises SpecError
    for a scene it cannot run on; ``history_dim(spec, markers, frame_period_s, dimension)`` is
    the largest state D its clouds record for a smoother; ``own_rts`` (``OwnRts``) is the
    method's own RTS smoother where the generic one (on the per-marker state) does not apply:
    the 3D rigid filter's, on SE(3)."""

    name: str
    run: Filter
    clouds: CloudBuilder | None = None
    update: UpdateBuilder | None = None
    finish: Callable[[FilterOutput, list[Cloud]], FilterOutput] = _unchanged
    check_scene: Callable[[FilterSpec, int], None] = _any_scene
    history_dim: Callable[[FilterSpec, int, float, int], int] = _motion_state_dim
    own_rts: OwnRts | None = None
    capabilities: MethodCapabilities = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "capabilities", CAPABILITIES[self.name])

    def __call__(
        self,
        problem: TrackingProblem,
        spec: FilterSpec,
        rng: np.random.Generator,
        hooks: FilterHooks,
    ) -> FilterOutput:
        return self.run(problem, spec, rng, hooks)

    @property
    def motion_models(self) -> tuple[str, ...]:
        return self.capabilities.motion_models

    @property
    def smoothers(self) -> tuple[str, ...]:
        """The smoothers (besides 'none') that can follow this method in a planar scene."""
        return self.capabilities.smoothers

    def check_spec(self, spec: FilterSpec, dimension: int = 2) -> None:
        """SpecError for a motion model or a smoother this method does not support (in a
        scene of D = ``dimension``)."""
        if spec.motion_model not in self.motion_models:
            raise SpecError(
                "filter.motion_model",
                f"motion model '{spec.motion_model}' works with method '{self.name}' only as "
                f"one of {list(self.motion_models)}",
            )
        smoothers = self.capabilities.smoothers_in(dimension)
        if spec.smoother != "none" and spec.smoother not in smoothers:
            users = [
                name
                for name, record in FILTERS.items()
                if spec.smoother in record.capabilities.smoothers_in(dimension)
            ]
            scene = "3D" if dimension == 3 else "planar"
            raise SpecError(
                "filter.smoother",
                f"in a {scene} scene smoother '{spec.smoother}' works with methods {users}, not "
                f"'{self.name}' (which takes {['none', *smoothers]})",
            )

    def check(self, spec: FilterSpec, markers: int, dimension: int = 2) -> None:
        """``check_spec``, then ``check_scene`` for a scene of ``markers`` markers in D =
        ``dimension``."""
        self.check_spec(spec, dimension)
        self.check_scene(spec, markers)


def _rigid(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """The planar rigid particle filter, or in 3D the SE(3) error-state filter (rigid3d)."""
    return (rigid3d_filter if problem.dimension == 3 else rigid)(problem, spec, rng, hooks)


def _rigid_clouds(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> list[Cloud]:
    if problem.dimension == 3:  # check_spec refuses particle smoothers in 3D before this
        raise SpecError("filter.smoother", "in 3D the rigid filter is a Kalman filter: use "
                        "smoother 'none' or 'rts'")
    return rigid_clouds(problem, spec, rng)


def _rigid_rts(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> tuple[FilterOutput, Callable[[], SmoothedArrays]]:
    """The 3D rigid filter's forward pass, and its RTS smoother to run after it."""
    result = rigid3d_pass(problem, spec, rng, hooks)
    return result.output, lambda: smooth_pass(result)


FILTERS: dict[str, FilterMethod] = {
    "bootstrap": FilterMethod("bootstrap", bootstrap, clouds=bootstrap_clouds),
    "sis": FilterMethod("sis", sis, clouds=sis_clouds),
    "regularized": FilterMethod("regularized", regularized, clouds=regularized_clouds),
    "rigid": FilterMethod(
        "rigid",
        _rigid,
        clouds=_rigid_clouds,
        finish=rigid_output,
        check_scene=check_rigid_scene,
        history_dim=rigid_history_dim,
        own_rts=_rigid_rts,
    ),
    "kf": FilterMethod("kf", kf, update=kf_update),
    "ekf": FilterMethod("ekf", ekf, update=ekf_update),
    "iekf": FilterMethod("iekf", iekf, update=iekf_update),
    "ukf": FilterMethod("ukf", ukf, update=ukf_update),
    "grid": FilterMethod("grid", grid_on_mocap, check_scene=_reject_mocap),
    "triangulate": FilterMethod("triangulate", triangulate_filter),
}

__all__ = [
    "FILTERS",
    "Cloud",
    "CloudBuilder",
    "Filter",
    "FilterHooks",
    "FilterMethod",
    "FilterOutput",
    "TrackingProblem",
]
