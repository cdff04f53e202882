"""The linear-Gaussian oracle shared by the filter, smoother and bound tests.

Per marker and coordinate: x_k = x_{k-1} + q w_k, y_k = x_k + r v_k, x_0 ~ N(m_0, p0^2), with
w, v ~ N(0, 1); the exact Kalman filter and RTS smoother are scalar recursions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.filters import TrackingProblem
from engine.filters.particle import LogLikelihood

Q_M, R_M, P0_M = 0.1, 0.08, 0.05


@dataclass(frozen=True)
class Moments:
    """Filtered and smoothed means and per-coordinate variances, ``(T, M, 2)``."""

    mean: np.ndarray
    var: np.ndarray
    smoothed_mean: np.ndarray
    smoothed_var: np.ndarray


def simulate(frames: int, markers: int, gap: slice, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Truth and observations ``(T, M, 2)``; marker 2 unobserved (NaN) over ``gap``."""
    rng = np.random.default_rng(seed)
    truth = np.cumsum(Q_M * rng.standard_normal((frames, markers, 2)), axis=0)
    observations = truth + R_M * rng.standard_normal((frames, markers, 2))
    observations[gap, 1] = np.nan
    return truth, observations


def kalman_rts(observations: np.ndarray, prior_mean: np.ndarray) -> Moments:
    """Exact Kalman filter and RTS smoother; NaN observations skip the update."""
    frames = observations.shape[0]
    mean, var, pred = (np.empty(observations.shape) for _ in range(3))
    m, p = prior_mean.copy(), np.full(prior_mean.shape, P0_M**2)
    for k in range(frames):
        if k > 0:
            p = p + Q_M**2
        pred[k] = p
        y = observations[k]
        seen = ~np.isnan(y)
        gain = p / (p + R_M**2)
        m = np.where(seen, m + gain * (np.nan_to_num(y) - m), m)
        p = np.where(seen, (1 - gain) * p, p)
        mean[k], var[k] = m, p
    s_mean, s_var = mean.copy(), var.copy()
    for k in range(frames - 2, -1, -1):
        g = var[k] / pred[k + 1]
        s_mean[k] = mean[k] + g * (s_mean[k + 1] - mean[k])
        s_var[k] = var[k] + g**2 * (s_var[k + 1] - pred[k + 1])
    return Moments(mean, var, s_mean, s_var)


def gaussian_log_likelihood(observations: np.ndarray) -> LogLikelihood:
    """log N(y_k; x, r^2 I) up to a constant, 0 where y_k is NaN."""

    def log_likelihood(k: int, positions: np.ndarray) -> np.ndarray:
        y = observations[k]
        residual = np.where(np.isnan(y), 0.0, positions - y)
        return -0.5 * np.sum(residual**2, axis=-1) / R_M**2

    return log_likelihood


def problem(prior_mean: np.ndarray, frames: int) -> TrackingProblem:
    """A TrackingProblem of the right shape (its bearings are unused by this likelihood)."""
    markers = prior_mean.shape[0]
    return TrackingProblem.of_bearings(
        bearings_rad=np.full((frames, markers, 1), np.nan),
        cameras_m=np.zeros((1, 2)),
        noise_std_rad=np.ones(1),
        prior_mean_m=prior_mean,
        frame_period_s=1.0,
    )
