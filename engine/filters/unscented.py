"""Unscented Kalman filter (the thesis' algorithm 3) for marker tracking, written against the
problem's sensor (``engine.sensors``: h, the residual, the mean of measurement samples); with
the planar bearing camera:

Scaled sigma points of van der Merwe (2004) for a state of dimension n, with
lambda = alpha² (n + kappa) - n::

    X_0 = x,  X_i = x + L_i,  X_{n+i} = x - L_i  (i = 1..n),  L_i the i-th column of
    the lower Cholesky factor of (n + lambda) P
    Wm_0 = lambda / (n + lambda),  Wc_0 = Wm_0 + 1 - alpha² + beta,
    Wm_i = Wc_i = 1 / (2 (n + lambda))

Defaults alpha = 1e-3, beta = 2, kappa = 0 (Wan & van der Merwe 2000). The motion is linear,
so the prediction is the exact x̄ = F x, P̄ = F P Fᵀ + Q (which the unscented transform
reproduces); the update draws sigma points from (x̄, P̄) and, per marker, stacks the cameras that
see it::

    Z_i = h(X_i),  z̄ = wrap(Z_0 + sum_i Wm_i wrap(Z_i - Z_0))      (angle mean, no ±pi jump)
    S = sum_i Wc_i wrap(Z_i - z̄) wrap(Z_i - z̄)ᵀ + R,  Pxz = sum_i Wc_i (X_i - x̄) wrap(Z_i - z̄)ᵀ
    K = Pxz S⁻¹,  x = x̄ + K wrap(z - z̄),  P = P̄ - K S Kᵀ

Degenerate (flagged, never NaN): a camera on top of a sigma point is left out of the update; a
covariance that needs repairing before its Cholesky factorisation; a singular S (zero gain);
an update that is not finite or positive definite (the prediction is kept).
"""

from __future__ import annotations

import numpy as np

from engine.errors import SpecError
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.gaussian import (
    GaussianUpdate,
    accept_update,
    kalman_gain,
    masked_noise,
    masked_residual,
    measurement_rows,
    observed_cameras,
    run_gaussian_filter,
    safe_cholesky,
)
from engine.geometry import BoolArray, FloatArray
from engine.motion_models import motion_model_of
from engine.sensors import Sensor
from engine.spec import FilterSpec


def merwe_weights(
    n: int, alpha: float, beta: float, kappa: float
) -> tuple[FloatArray, FloatArray, float]:
    """Mean and covariance weights ``(2n + 1,)`` and lambda of the scaled sigma points."""
    lam = alpha**2 * (n + kappa) - n
    if not n + lam > 0:
        raise SpecError(
            "filter.ukf_kappa",
            f"alpha^2 (D + kappa) = {n + lam:g} must be > 0 (D = {n} state dimensions)",
        )
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - alpha**2 + beta)
    return Wm, Wc, lam


def sigma_points(x: FloatArray, P: FloatArray, lam: float) -> tuple[FloatArray, BoolArray]:
    """Sigma points ``(M, 2n + 1, n)`` of stacked means ``(M, n)`` and covariances
    ``(M, n, n)``, and which covariances had to be repaired to be factorised."""
    n = x.shape[-1]
    L, repaired = safe_cholesky((n + lam) * P)
    columns = np.swapaxes(L, -1, -2)  # (M, n, n): row i is the i-th column of L
    centre = x[:, None, :]
    return np.concatenate([centre, centre + columns, centre - columns], axis=1), repaired


def unscented_update(
    x_pred: FloatArray,
    P_pred: FloatArray,
    z: FloatArray,
    sensor: Sensor,
    weights: tuple[FloatArray, FloatArray, float],
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One frame's UKF update of every marker under ``sensor`` (x̄ ``(M, D)``, P̄ ``(M, D, D)``,
    measurements ``(M, C, *Z)``). Returns (x, P, degenerate ``(M,)``)."""
    Wm, Wc, lam = weights
    markers, samples = x_pred.shape[0], 2 * x_pred.shape[-1] + 1
    X, repaired = sigma_points(x_pred, P_pred, lam)
    points = X[..., : sensor.dimension]  # (M, 2n + 1, P): the sample axis as the marker axis
    observed = observed_cameras(z)
    close = sensor.singular(points).any(axis=1) & observed
    used = observed & ~close
    rows = measurement_rows(sensor, used)
    Z = sensor.project(points)  # (M, 2n + 1, C, *Z)
    z_mean = sensor.sample_mean(Z, Wm)
    spread = sensor.residual(Z, z_mean[:, None]).reshape(markers, samples, -1)
    dZ = np.where(rows[:, None, :], spread, 0.0)
    weighted = np.swapaxes(dZ * Wc[:, None], -1, -2)  # (M, R, 2n + 1)
    S = weighted @ dZ + masked_noise(measurement_rows(sensor, sensor.noise_std), rows)
    Pxz = np.swapaxes(X - x_pred[:, None, :], -1, -2) @ np.swapaxes(weighted, -1, -2)
    K, singular = kalman_gain(Pxz, S)
    x_new = x_pred + np.einsum("mdc,mc->md", K, masked_residual(sensor, z, z_mean, used))
    P_new = P_pred - K @ S @ np.swapaxes(K, -1, -2)
    x, P, fell_back = accept_update(x_pred, P_pred, x_new, P_new)
    return x, P, close.any(axis=-1) | repaired | singular | fell_back


def ukf_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The UKF's per-frame update, its sigma-point weights from the motion model's D."""
    d = motion_model_of(spec, problem.frame_period_s, problem.dimension).state_dim
    weights = merwe_weights(d, spec.ukf_alpha, spec.ukf_beta, spec.ukf_kappa)
    sensor = problem.sensor

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        return unscented_update(x, P, problem.measured[k], sensor, weights)

    return update


def ukf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Unscented Kalman filter with scaled sigma points (``ukf_alpha``, ``ukf_beta``,
    ``ukf_kappa``)."""
    return run_gaussian_filter(problem, spec, rng, hooks, ukf_update(problem, spec))
