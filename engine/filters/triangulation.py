"""The ``triangulate`` method: the industry's per-frame reconstruction, as a filter record.

Every frame and marker on its own (no motion model, no particles): the sensor's position fix
(``Sensor.position_fixes``; for pinhole cameras the DLT over every camera that sees the marker,
undistorted, refined by Gauss-Newton steps on the reprojection error), with its covariance from
the Gauss-Newton normal equations, H⁻¹ = (sum_c J_cᵀ J_c / sigma_c²)⁻¹ (the inverse Fisher
information of the cameras that saw it). Where fewer than two cameras see the marker there is
no fix; then, with ``gap_fill`` "spline", the interior gaps are filled by each marker's cubic
spline through its fixes (``engine.gap_fill.spline_fill``: the commercial systems' default).
A frame still without a position (a gap at either end, or no gap fill) holds the nearest fix
in time (the previous one, else the next; a marker never triangulated holds the prior mean,
and, without one (no truth at frame 0, no ``prior_mean_m``), the mean of the other markers'
estimates in that frame: the body's position, truth-free), so that every frame has an
estimate, and is flagged ``degenerate`` (the method lost the marker there: its error counts).
Filled and held frames have no covariance (NaN).

A per-frame reconstruction predicts nothing, so it has no consistency test of its own: its
trace tests no measurement (NIS 0 with 0 degrees of freedom in every frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.consistency import ConsistencyTrace
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.gap_fill import spline_fill
from engine.geometry import BoolArray, FloatArray
from engine.spec import FilterSpec


@dataclass(frozen=True)
class TriangulationOutput(FilterOutput):
    """The per-frame fixes as a filter output, with an empty consistency trace."""

    consistency: ConsistencyTrace


def hold_nearest(positions_m: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Fill every frame without a position ``(T, M, D)`` (any NaN coordinate) with the marker's
    previous position, else its next one; returns the positions and the frames held ``(T, M)``
    (a marker with no position at all stays NaN)."""
    missing: BoolArray = np.asarray(np.isnan(positions_m).any(axis=-1))
    frames = positions_m.shape[0]
    index = np.arange(frames)[:, None]
    previous = np.maximum.accumulate(np.where(missing, -1, index), axis=0)
    following = np.minimum.accumulate(np.where(missing, frames, index)[::-1], axis=0)[::-1]
    source = np.where(previous >= 0, previous, np.minimum(following, frames - 1))
    held = np.take_along_axis(positions_m, source[..., None], axis=0)
    filled: FloatArray = np.where(missing[..., None], held, positions_m)
    return filled, missing


def triangulate_filter(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Per-frame position fixes, optionally spline gap-filled (module docstring)."""
    frames, markers, _ = problem.shape
    fixes = problem.sensor.position_fixes(problem.measured)
    valid = fixes.valid
    points = np.where(valid[..., None], fixes.points_m, np.nan)
    covariances = np.where(valid[..., None, None], fixes.covariances_m2, np.nan)
    if spec.gap_fill == "spline":
        points, _ = spline_fill(points)
    estimates, held = hold_nearest(points)
    never = np.isnan(estimates).any(axis=-1).all(axis=0)  # (M,): not one fix in the run
    estimates[:, never] = problem.prior_mean_m[never]
    unplaced = never & np.isnan(problem.prior_mean_m).any(axis=-1)  # no prior either
    if unplaced.any() and not unplaced.all():
        estimates[:, unplaced] = estimates[:, ~unplaced].mean(axis=1, keepdims=True)
    weights = np.ones((1, markers))
    for k in range(frames):
        hooks.observe(k, estimates[k][None], weights)
        hooks.frame_done(k, frames)
    shape = (frames, markers)
    return TriangulationOutput(
        estimates_m=estimates,
        covariances_m2=covariances,
        ess=np.ones(shape),
        resampled=np.zeros(shape, dtype=bool),
        degenerate=np.asarray(held | fixes.degenerate),
        consistency=ConsistencyTrace.from_nis(np.zeros(frames), np.zeros(frames)),
    )
