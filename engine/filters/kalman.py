"""Linear Kalman filter (the thesis' algorithm 1) on per-frame position fixes.

The measurements are not linear in the position, so ``kf`` first turns each frame's
measurements of a marker into a linear pseudo-measurement: the sensor's position fix
(``Sensor.position_fixes``: for the bearing camera the Fisher-weighted least-squares
intersection of the bearing lines, for a pinhole camera the triangulation; see
``engine.sensors``) with its covariance R_k (the inverse Fisher information of the cameras
that saw the marker), then runs the exact linear Kalman filter on it (H = [I_D 0])::

    S = P̄_pp + R,  K = P̄ Hᵀ S⁻¹,  x = x̄ + K (p - x̄_p),  P = (I - K H) P̄ (I - K H)ᵀ + K R Kᵀ.

A marker without a fix (fewer than two cameras) is predicted only; a degenerate fix (parallel
lines, a camera left out) is flagged.
"""

from __future__ import annotations

import numpy as np

from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.gaussian import (
    GaussianUpdate,
    accept_update,
    joseph,
    kalman_gain,
    run_gaussian_filter,
)
from engine.geometry import BoolArray, FloatArray
from engine.spec import FilterSpec


def position_update(
    x_pred: FloatArray, P_pred: FloatArray, point_m: FloatArray, cov_m2: FloatArray,
    valid: BoolArray,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Linear KF update of stacked states with position pseudo-measurements ``(M, P)``,
    covariances ``(M, P, P)``, where ``valid`` ``(M,)``. Returns (x, P, degenerate)."""
    markers, d = x_pred.shape
    p = point_m.shape[-1]
    H = np.zeros((markers, p, d))
    H[:, :, :p] = np.where(valid[:, None, None], np.eye(p), 0.0)
    R = np.where(valid[:, None, None], cov_m2, np.eye(p))
    PHt = P_pred @ np.swapaxes(H, -1, -2)
    K, singular = kalman_gain(PHt, H @ PHt + R)
    innovation = np.where(valid[:, None], point_m - x_pred[:, :p], 0.0)
    x_new = x_pred + np.einsum("mdc,mc->md", K, innovation)
    x, P, fell_back = accept_update(x_pred, P_pred, x_new, joseph(P_pred, K, H, R))
    return x, P, singular | fell_back


def kf_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The KF's per-frame update on the sensor's position fixes (all frames computed here)."""
    fixes = problem.sensor.position_fixes(problem.measured)
    points, covs, valid, degenerate = (
        fixes.points_m, fixes.covariances_m2, fixes.valid, fixes.degenerate
    )

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        x, P, bad = position_update(x, P, points[k], covs[k], valid[k])
        return x, P, bad | degenerate[k]

    return update


def kf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Linear Kalman filter on per-frame position fixes (see the module docstring)."""
    return run_gaussian_filter(problem, spec, rng, hooks, kf_update(problem, spec))
