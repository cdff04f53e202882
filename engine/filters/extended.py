"""Extended and iterated extended Kalman filters for bearing-only marker tracking.

EKF (the thesis' algorithm 2), per marker, with the cameras that see it stacked
(see ``engine.filters.gaussian`` for the masking of the others)::

    H  = dh/dx at x̄,  h_c(x) = atan2(y - y_c, x - x_c),  H_c = [-(y - y_c), x - x_c, 0...] / r_c²
    ν  = wrap(z - h(x̄)),  S = H P̄ Hᵀ + R,  K = P̄ Hᵀ S⁻¹
    x  = x̄ + K ν,  P = (I - K H) P̄ (I - K H)ᵀ + K R Kᵀ   (Joseph form)

Iterated EKF (Gauss-Newton on the MAP cost, Bell & Cathey 1993): from x_0 = x̄,

    H_i = dh/dx at x_i,  K_i = P̄ H_iᵀ (H_i P̄ H_iᵀ + R)⁻¹
    x_{i+1} = x̄ + K_i (wrap(z - h(x_i)) - H_i (x̄ - x_i))

until no marker's iterate moves more than ``iekf_tolerance_m`` or after ``iekf_iterations``
iterations (a converged marker is frozen); P uses the last K_i, H_i (Joseph form). One iteration
is exactly the EKF.

Degenerate (flagged, never NaN): a camera sitting on the linearisation point is left out of the
update; a singular S gives zero gain (the prediction is kept); an update that is not finite or
not positive definite falls back on the prediction.
"""

from __future__ import annotations

import numpy as np

from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.gaussian import (
    accept_update,
    bearing_jacobian,
    bearing_update_inputs,
    joseph,
    kalman_gain,
    masked_noise,
    masked_residual,
    run_gaussian_filter,
)
from engine.geometry import BoolArray, FloatArray
from engine.spec import FilterSpec


def _linearised_gain(
    P_pred: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """K = P̄ Hᵀ (H P̄ Hᵀ + R)⁻¹ and which innovation covariances were singular."""
    PHt = P_pred @ np.swapaxes(H, -1, -2)
    return kalman_gain(PHt, H @ PHt + R)


def iterated_bearing_update(
    x_pred: FloatArray,
    P_pred: FloatArray,
    z_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
    iterations: int,
    tolerance_m: float,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One frame's (iterated) EKF update of every marker: x̄ ``(M, D)``, P̄ ``(M, D, D)``,
    bearings ``(M, C)`` (NaN = not observed). Returns (x, P, degenerate ``(M,)``)."""
    d = x_pred.shape[-1]
    degenerate = np.zeros(x_pred.shape[0], dtype=bool)
    x_i = x_pred
    active = np.ones(x_pred.shape[0], dtype=bool)
    K = np.zeros((*z_rad.shape[:1], d, z_rad.shape[1]))
    H = np.zeros((*z_rad.shape, d))
    R = masked_noise(noise_std_rad, np.zeros(z_rad.shape, dtype=bool))
    for _ in range(iterations):
        used, close, dx, dy = bearing_update_inputs(z_rad, x_i[:, :2], cameras_m)
        degenerate |= close.any(axis=-1) & active
        H_i = bearing_jacobian(dx, dy, used, d)
        R_i = masked_noise(noise_std_rad, used)
        K_i, singular = _linearised_gain(P_pred, H_i, R_i)
        degenerate |= singular & active
        residual = masked_residual(z_rad, np.arctan2(dy, dx), used)
        residual -= np.einsum("mcd,md->mc", H_i, x_pred - x_i)
        x_next = x_pred + np.einsum("mdc,mc->md", K_i, residual)
        K = np.where(active[:, None, None], K_i, K)
        H = np.where(active[:, None, None], H_i, H)
        R = np.where(active[:, None, None], R_i, R)
        step = np.abs(x_next - x_i).max(axis=-1)
        x_i = np.where(active[:, None], x_next, x_i)
        active &= ~(step <= tolerance_m)
        if not active.any():
            break
    x, P, fell_back = accept_update(x_pred, P_pred, x_i, joseph(P_pred, K, H, R))
    return x, P, degenerate | fell_back


def ekf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Extended Kalman filter (algorithm 2) on the bearings, all cameras of a frame stacked."""

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        return iterated_bearing_update(
            x, P, problem.bearings_rad[k], problem.cameras_m, problem.noise_std_rad, 1, 0.0
        )

    return run_gaussian_filter(problem, spec, rng, hooks, update)


def iekf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Iterated EKF: Gauss-Newton iterations of the update (``iekf_iterations``,
    ``iekf_tolerance_m``)."""

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        return iterated_bearing_update(
            x, P, problem.bearings_rad[k], problem.cameras_m, problem.noise_std_rad,
            spec.iekf_iterations, spec.iekf_tolerance_m,
        )

    return run_gaussian_filter(problem, spec, rng, hooks, update)
