"""Linear Kalman filter (the thesis' algorithm 1) on triangulated positions.

Bearings are not linear in the position, so ``kf`` first turns each frame's bearings of a marker
into a linear pseudo-measurement: the weighted least-squares intersection of the bearing lines
with its covariance, then runs the exact linear Kalman filter on it (H = [I_2 0])::

    line c: n_cᵀ (p - camera_c) = 0,  n_c = (-sin z_c, cos z_c),  residual ≈ r_c v_c
    J = sum_c n_c n_cᵀ / (sigma_c² r_c²),  p = J⁻¹ sum_c n_c n_cᵀ camera_c / (sigma_c² r_c²),
    Cov(p) ≈ J⁻¹ (the Fisher information of the bearings at p)

with the ranges r_c taken from a first, range-unweighted intersection. A marker seen by fewer
than two cameras has no pseudo-measurement (prediction only); two or more lines that are
(numerically) parallel are flagged degenerate and skipped, and so is a camera on which the first
intersection sits (its range, hence its weight, is undefined). The KF update::

    S = P̄_pp + R,  K = P̄ Hᵀ S⁻¹,  x = x̄ + K (p - x̄_p),  P = (I - K H) P̄ (I - K H)ᵀ + K R Kᵀ.
"""

from __future__ import annotations

import numpy as np

from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.gaussian import (
    CAMERA_CLEARANCE_M,
    SINGULAR_RCOND,
    GaussianUpdate,
    accept_update,
    joseph,
    kalman_gain,
    run_gaussian_filter,
    symmetrise,
)
from engine.geometry import BoolArray, FloatArray
from engine.spec import FilterSpec


def _intersect(
    normals: FloatArray, weights: FloatArray, cameras_m: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Solve (sum w n nᵀ) p = sum w n nᵀ camera; returns p ``(..., 2)``, the normal matrix
    ``(..., 2, 2)`` and whether it is well conditioned (eigenvalue ratio > SINGULAR_RCOND)."""
    A = np.einsum("...c,...ci,...cj->...ij", weights, normals, normals)
    b = np.einsum("...c,...ci,...cj,cj->...i", weights, normals, normals, cameras_m)
    finite = np.isfinite(A).all(axis=(-2, -1))
    safe = np.where(finite[..., None, None], A, np.eye(2))
    eig = np.linalg.eigvalsh(safe)
    good = finite & (eig[..., 0] > SINGULAR_RCOND * eig[..., 1]) & (eig[..., 0] > 0.0)
    A_safe = np.where(good[..., None, None], A, np.eye(2))
    p = np.linalg.solve(A_safe, np.where(good[..., None], b, 0.0)[..., None])[..., 0]
    return p, A_safe, good


def triangulate_weighted(
    bearings_rad: FloatArray, cameras_m: FloatArray, noise_std_rad: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
    """Pseudo-measurements of every frame and marker from bearings ``(T, M, C)``.

    Returns points ``(T, M, 2)``, covariances ``(T, M, 2, 2)``, ``valid`` ``(T, M)`` (at least
    two usable, non-parallel lines) and ``degenerate`` ``(T, M)`` (two or more lines, but
    parallel; or a camera dropped because the intersection sits on it). Invalid entries hold 0
    and the identity.
    """
    observed = ~np.isnan(bearings_rad)
    z = np.where(observed, bearings_rad, 0.0)
    normals = np.stack([-np.sin(z), np.cos(z)], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):  # zero noise: infinite weight, flagged
        first_w = np.where(observed, 1.0 / noise_std_rad**2, 0.0)
        first, _, first_ok = _intersect(normals, first_w, cameras_m)
        ranges = np.linalg.norm(first[..., None, :] - cameras_m, axis=-1)  # (T, M, C)
        on_camera = observed & first_ok[..., None] & (ranges <= CAMERA_CLEARANCE_M)
        usable = observed & first_ok[..., None] & ~on_camera
        w = np.where(usable, 1.0 / (noise_std_rad**2 * np.where(usable, ranges, 1.0) ** 2), 0.0)
        points, J, ok = _intersect(normals, w, cameras_m)
    valid = ok & first_ok & (usable.sum(axis=-1) >= 2)
    cov = np.where(valid[..., None, None], symmetrise(np.asarray(np.linalg.inv(J))), np.eye(2))
    points = np.where(valid[..., None], points, 0.0)
    degenerate = ((observed.sum(axis=-1) >= 2) & ~valid) | on_camera.any(axis=-1)
    return points, cov, valid, degenerate


def position_update(
    x_pred: FloatArray, P_pred: FloatArray, point_m: FloatArray, cov_m2: FloatArray,
    valid: BoolArray,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Linear KF update of stacked states with position pseudo-measurements ``(M, 2)``,
    covariances ``(M, 2, 2)``, where ``valid`` ``(M,)``. Returns (x, P, degenerate)."""
    markers, d = x_pred.shape
    H = np.zeros((markers, 2, d))
    H[:, :, :2] = np.where(valid[:, None, None], np.eye(2), 0.0)
    R = np.where(valid[:, None, None], cov_m2, np.eye(2))
    PHt = P_pred @ np.swapaxes(H, -1, -2)
    K, singular = kalman_gain(PHt, H @ PHt + R)
    innovation = np.where(valid[:, None], point_m - x_pred[:, :2], 0.0)
    x_new = x_pred + np.einsum("mdc,mc->md", K, innovation)
    x, P, fell_back = accept_update(x_pred, P_pred, x_new, joseph(P_pred, K, H, R))
    return x, P, singular | fell_back


def kf_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The KF's per-frame update on the weighted triangulations (all frames computed here)."""
    points, covs, valid, degenerate = triangulate_weighted(
        problem.bearings_rad, problem.cameras_m, problem.noise_std_rad
    )

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        x, P, bad = position_update(x, P, points[k], covs[k], valid[k])
        return x, P, bad | degenerate[k]

    return update


def kf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Linear Kalman filter on per-frame weighted triangulations (see the module docstring)."""
    return run_gaussian_filter(problem, spec, rng, hooks, kf_update(problem, spec))
