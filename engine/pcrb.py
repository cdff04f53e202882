"""Posterior Cramér-Rao bound (PCRB) of the per-marker tracking problem, filtering and smoothing.

For x_k = F x_{k-1} + q_k, q_k ~ N(0, Q), x_0 ~ N(m_0, P_0), and bearings z_c = h_c(x) + v_c,
v_c ~ N(0, sigma_c^2), from the cameras c that see the marker at frame k, the Fisher information
J_k of the state bounds every estimator's error: E[(x̂_k - x_k)(x̂_k - x_k)^T] >= J_k^{-1}.
Tichavsky, Muravchik & Nehorai (1998) give the recursion

    J_{k+1} = D22 - D21 (J_k + D11)^{-1} D12,
    D11 = F^T Q^{-1} F,  D12 = D21^T = -F^T Q^{-1},  D22 = Q^{-1} + J_z(k+1),

with the measurement information J_z(k) = E[H_k^T R^{-1} H_k] = sum_c g_c g_c^T / sigma_c^2 over
the cameras that see the marker (a missing measurement contributes nothing), g_c the gradient of
the bearing h_c(x) = atan2(y - y_c, x - x_c) in the position: g_c = (-dy, dx) / r^2. The
expectation is taken along the true trajectory (the truth is the state the information is
evaluated at; for the deterministic generators it is the exact expectation over the measurement
noise, for a random-walk truth one realisation of the Monte Carlo average over truths).

By the matrix inversion lemma the recursion is the information form of a Kalman filter,
J_{k+1} = (F J_k^{-1} F^T + Q)^{-1} + J_z(k+1), which is what is computed here in covariance
form (Q may be singular, as in the piecewise-constant constant-velocity model):

    P̄_{k+1} = F P_k F^T + Q,   P_{k+1} = (I + P̄_{k+1} E J_z E^T)^{-1} P̄_{k+1},

E = [I_2 0]^T embedding the position block. Frame 0 is the prior updated with frame 0's
information, as the filters do. The smoothing bound (the PCRB of p(x_k | z_{0:T-1})) follows from
the same matrices by the Rauch-Tung-Striebel backward pass (Šimandl, Královec & Tichavský 2001):

    G_k = P_k F^T P̄_{k+1}^{-1},   Ps_k = P_k + G_k (Ps_{k+1} - P̄_{k+1}) G_k^T.

The bound on the RMS position error is sqrt(trace of the position block) (in mm). It is a strict
lower bound only when the truth follows the filter's own motion model (the ``random_walk`` motion
generator with the filter's process noise); on the smooth preset paths it is a reference curve
computed under the filter's model, not a bound.
"""

from __future__ import annotations

import numpy as np

from engine.geometry import BoolArray, FloatArray
from engine.sensors import Sensor


def measurement_information(truth_m: FloatArray, sensor: Sensor, visible: BoolArray) -> FloatArray:
    """Position Fisher information of each frame's measurements ``(T, M, P, P)`` (P = the
    sensor's dimension; 1/m^2 for bearings).

    truth_m ``(T, M, P)`` (NaN: unknown, no information), visible ``(T, M, C)``:
    J = sum_c [visible] G_c^T G_c / sigma_c^2 with G_c = dh_c/dx ``(prod(Z), P)`` the sensor's
    Jacobian at the truth (independent components of std sigma_c); a camera whose Jacobian is
    not finite there (the point on it) contributes nothing.
    """
    known = np.asarray(np.isfinite(truth_m).all(axis=-1))
    safe = np.where(known[..., None], truth_m, 0.0)
    g = sensor.jacobian(safe)  # (T, M, C, *Z, P)
    finite = np.isfinite(g).reshape(*g.shape[:3], -1).all(axis=-1)
    usable = visible & known[..., None] & finite
    g = np.where(usable.reshape(*usable.shape, *[1] * (g.ndim - 3)), g, 0.0)
    w = np.where(usable, 1.0 / sensor.noise_std**2, 0.0)
    if g.ndim == 4:  # scalar measurements (bearings): (T, M, C, P)
        info: FloatArray = np.einsum("tmc,tmci,tmcj->tmij", w, g, g)
    else:
        g = g.reshape(*g.shape[:3], -1, g.shape[-1])
        info = np.einsum("tmc,tmczi,tmczj->tmij", w, g, g)
    return info


def _symmetrise(P: FloatArray) -> FloatArray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def information_recursion(
    F: FloatArray, Q: FloatArray, P0: FloatArray, info: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Filtering bound ``P_k = J_k^{-1}`` ``(T, M, D, D)`` and predicted ``P̄_k`` (P̄_0 = P_0).

    F, Q, P0 ``(D, D)``; info ``(T, M, 2, 2)`` the position information J_z of each frame.
    """
    frames, markers, p = info.shape[:3]
    d = F.shape[0]
    eye = np.eye(d)
    filtered = np.empty((frames, markers, d, d))
    predicted = np.empty((frames, markers, d, d))
    P = np.broadcast_to(P0, (markers, d, d))
    for k in range(frames):
        P_pred = P if k == 0 else _symmetrise(F @ P @ F.T + Q)
        A = np.broadcast_to(eye, (markers, d, d)).copy()
        A[:, :, :p] += P_pred[:, :, :p] @ info[k]  # I + P̄ E J_z E^T
        P = _symmetrise(np.asarray(np.linalg.solve(A, P_pred), dtype=float))
        predicted[k], filtered[k] = P_pred, P
    return filtered, predicted


def smoothing_recursion(F: FloatArray, filtered: FloatArray, predicted: FloatArray) -> FloatArray:
    """Smoothing bound ``Ps_k`` ``(T, M, D, D)``: the RTS backward pass over the bound matrices.

    G_k = P_k F^T P̄_{k+1}^{-1},  Ps_k = P_k + G_k (Ps_{k+1} - P̄_{k+1}) G_k^T.
    """
    smoothed = filtered.copy()
    for k in range(filtered.shape[0] - 2, -1, -1):
        P, P_next = filtered[k], predicted[k + 1]
        G = np.swapaxes(np.linalg.solve(P_next, F @ P), -1, -2)  # P F^T P̄^{-1} (P̄ symmetric)
        smoothed[k] = _symmetrise(P + G @ (smoothed[k + 1] - P_next) @ np.swapaxes(G, -1, -2))
    return smoothed


def tichavsky_recursion(
    F: FloatArray, Q: FloatArray, P0: FloatArray, info: FloatArray
) -> FloatArray:
    """The literal recursion J_{k+1} = D22 - D21 (J_k + D11)^{-1} D12 (Q invertible), returning
    the information matrices ``(T, M, D, D)``; a reference for ``information_recursion``."""
    d, p = F.shape[0], info.shape[-1]
    Qi = np.linalg.inv(Q)
    D11, D12 = F.T @ Qi @ F, -F.T @ Qi
    E = np.zeros((d, p))
    E[:p, :p] = np.eye(p)
    frames, markers = info.shape[:2]
    out = np.empty((frames, markers, d, d))
    J = np.linalg.inv(P0) + E @ info[0] @ E.T
    out[0] = J
    for k in range(1, frames):
        D22 = Qi + E @ info[k] @ E.T
        J = D22 - D12.T @ np.linalg.solve(J + D11, np.broadcast_to(D12, J.shape))
        out[k] = J
    return out


def position_rmse_bound_mm(P: FloatArray, dimension: int = 2) -> FloatArray:
    """sqrt(trace of the position block) (P_xx + P_yy in the plane) in mm for stacked state
    covariances ``(..., D, D)`` in m^2 whose first ``dimension`` components are the position."""
    trace = P[..., 0, 0]
    for i in range(1, dimension):
        trace = trace + P[..., i, i]
    return np.asarray(1000.0 * np.sqrt(np.maximum(trace, 0.0)))


def sensor_pcrb_series_mm(
    truth_m: FloatArray,
    sensor: Sensor,
    visible: BoolArray,
    F: FloatArray,
    Q: FloatArray,
    P0: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Filtering and smoothing bounds on the RMS position error, ``(T, M)`` each in mm, for
    the measurements of ``sensor`` (truth ``(T, M, P)``, P the sensor's dimension).

    NaN where the truth is unknown (no error is computed there either); the recursion still
    runs through those frames (prediction only).
    """
    info = measurement_information(truth_m, sensor, visible)
    filtered, predicted = information_recursion(F, Q, P0, info)
    smoothed = smoothing_recursion(F, filtered, predicted)
    known = np.isfinite(truth_m).all(axis=-1)
    p = truth_m.shape[-1]
    return (
        np.where(known, position_rmse_bound_mm(filtered, p), np.nan),
        np.where(known, position_rmse_bound_mm(smoothed, p), np.nan),
    )


def rmse_bound_mm(series_mm: FloatArray) -> FloatArray:
    """Per marker ``(M,)``: sqrt(mean_k bound_k^2) over the frames with a value (the bound on a
    marker's RMSE over the run, comparable with its ``rmse_mm``); NaN for a marker with none."""
    squared = series_mm**2
    counts = np.sum(~np.isnan(squared), axis=0)
    totals = np.nansum(squared, axis=0)
    return np.asarray(np.where(counts > 0, np.sqrt(totals / np.maximum(counts, 1)), np.nan))
