"""Extended and iterated extended Kalman filters for marker tracking, written against the
problem's sensor (``engine.sensors``: h, its Jacobian, the residual); the planar bearing camera:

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
    GaussianUpdate,
    accept_update,
    joseph,
    kalman_gain,
    masked_noise,
    masked_residual,
    measurement_rows,
    run_gaussian_filter,
    sensor_jacobian,
    sensor_update_inputs,
)
from engine.geometry import BoolArray, FloatArray
from engine.sensors import Sensor
from engine.spec import FilterSpec


def _linearised_gain(
    P_pred: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """K = P̄ Hᵀ (H P̄ Hᵀ + R)⁻¹ and which innovation covariances were singular."""
    PHt = P_pred @ np.swapaxes(H, -1, -2)
    return kalman_gain(PHt, H @ PHt + R)


def iterated_update(
    x_pred: FloatArray,
    P_pred: FloatArray,
    z: FloatArray,
    sensor: Sensor,
    iterations: int,
    tolerance_m: float,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One frame's (iterated) EKF update of every marker under ``sensor``: x̄ ``(M, D)``,
    P̄ ``(M, D, D)``, measurements ``(M, C, *Z)`` (NaN = not observed). Returns
    (x, P, degenerate ``(M,)``)."""
    d, p = x_pred.shape[-1], sensor.dimension
    markers = x_pred.shape[0]
    degenerate = np.zeros(markers, dtype=bool)
    x_i = x_pred
    active = np.ones(markers, dtype=bool)
    noise = measurement_rows(sensor, sensor.noise_std)
    rows = noise.shape[-1]
    K = np.zeros((markers, d, rows))
    H = np.zeros((markers, rows, d))
    R = masked_noise(noise, np.zeros((markers, rows), dtype=bool))
    for _ in range(iterations):
        points = x_i[:, :p]
        used, close = sensor_update_inputs(sensor, z, points)
        degenerate |= close.any(axis=-1) & active
        H_i = sensor_jacobian(sensor, points, used, d)
        R_i = masked_noise(noise, measurement_rows(sensor, used))
        K_i, singular = _linearised_gain(P_pred, H_i, R_i)
        degenerate |= singular & active
        residual = masked_residual(sensor, z, sensor.project(points), used)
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


def ekf_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The EKF's per-frame update: one linearisation of the stacked cameras."""
    sensor = problem.sensor

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        return iterated_update(x, P, problem.measured[k], sensor, 1, 0.0)

    return update


def iekf_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The iterated EKF's per-frame update (``iekf_iterations``, ``iekf_tolerance_m``)."""
    sensor = problem.sensor

    def update(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        return iterated_update(
            x, P, problem.measured[k], sensor, spec.iekf_iterations, spec.iekf_tolerance_m
        )

    return update


def ekf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Extended Kalman filter (algorithm 2) on the bearings, all cameras of a frame stacked."""
    return run_gaussian_filter(problem, spec, rng, hooks, ekf_update(problem, spec))


def iekf(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Iterated EKF: Gauss-Newton iterations of the update (``iekf_iterations``,
    ``iekf_tolerance_m``)."""
    return run_gaussian_filter(problem, spec, rng, hooks, iekf_update(problem, spec))
