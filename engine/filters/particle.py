"""Sequential importance sampling with resampling (the thesis' algorithms 8 and 9).

One independent filter per marker, all advanced together: states ``(N, M, D)``, log-weights
``(N, M)``. Only the current frame's particles are kept.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.likelihood import bearing_log_likelihood
from engine.geometry import FloatArray
from engine.motion_models import MOTION_MODELS
from engine.resampling import RESAMPLERS
from engine.spec import FilterSpec

LOG_UNDERFLOW = float(np.log(np.finfo(float).tiny))
"""Below this log-likelihood a weight underflows to zero in the linear domain."""


def weighted_moments(positions_m: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Posterior mean ``(M, 2)`` and covariance ``(M, 2, 2)`` of a weighted cloud ``(N, M, 2)``.

    mu = sum_i w_i x_i, Sigma = sum_i w_i (x_i - mu)(x_i - mu)^T.
    """
    x, y = positions_m[..., 0], positions_m[..., 1]
    wx, wy = weights * x, weights * y
    mean = np.stack([wx.sum(axis=0), wy.sum(axis=0)], axis=-1)
    # E[x x^T] - mu mu^T: positions are metres from the origin and spreads are >= micrometres,
    # far from float64 cancellation.
    sxx = (wx * x).sum(axis=0) - mean[:, 0] ** 2
    sxy = (wx * y).sum(axis=0) - mean[:, 0] * mean[:, 1]
    syy = (wy * y).sum(axis=0) - mean[:, 1] ** 2
    cov = np.stack([np.stack([sxx, sxy], axis=-1), np.stack([sxy, syy], axis=-1)], axis=-2)
    return mean, cov


def normalise_log_weights(log_weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Log-weights minus their log-sum-exp per column, and the linear weights ``(N, M)``."""
    peak = log_weights.max(axis=0)
    shifted = log_weights - peak
    weights = np.exp(shifted)
    total = weights.sum(axis=0)
    weights /= total
    return shifted - np.log(total), weights


LogLikelihood = Callable[[int, FloatArray], FloatArray]


def bearing_likelihood_of(problem: TrackingProblem) -> LogLikelihood:
    """The bearing log-likelihood of frame k's measurements in ``problem``."""

    def log_likelihood(frame: int, positions_m: FloatArray) -> FloatArray:
        return bearing_log_likelihood(
            positions_m, problem.bearings_rad[frame], problem.cameras_m, problem.noise_std_rad
        )

    return log_likelihood


def run_particle_filter(
    problem: TrackingProblem,
    spec: FilterSpec,
    rng: np.random.Generator,
    hooks: FilterHooks,
    ess_fraction: float,
    log_likelihood: LogLikelihood | None = None,
) -> FilterOutput:
    """SIS that resamples a marker's filter when its ESS < ess_fraction * N.

    ``log_likelihood(k, positions (N, M, 2)) -> (N, M)`` defaults to the bearing likelihood of
    ``problem``; passing another measurement model reuses the same filter (the tests do, with a
    linear-Gaussian one, against an exact Kalman filter).

    At frame k: propagate x_k ~ p(x_k | x_{k-1}) (the prior at k = 0), then
    log w_k = log w_{k-1} + log p(z_k | x_k), normalised by log-sum-exp; ESS = 1 / sum w^2.
    ``ess_fraction`` > 1 resamples every frame (bootstrap SIR). A marker whose every particle
    likelihood underflows is flagged degenerate; the log domain still ranks its particles, so
    no weight becomes NaN. A non-finite likelihood skips the update (prediction only).
    """
    frames, markers, _ = problem.shape
    n = spec.particles
    if log_likelihood is None:
        log_likelihood = bearing_likelihood_of(problem)
    model = MOTION_MODELS[spec.motion_model](spec, problem.frame_period_s)
    resample = RESAMPLERS[spec.resampling]
    estimates = np.empty((frames, markers, 2))
    covariances = np.empty((frames, markers, 2, 2))
    ess = np.empty((frames, markers))
    resampled = np.zeros((frames, markers), dtype=bool)
    degenerate = np.zeros((frames, markers), dtype=bool)
    flat_offset = np.arange(markers)
    identity = np.arange(n)[:, None]

    states = model.sample_prior(problem.prior_mean_m, spec.prior_std_m, n, rng)
    log_weights = np.full((n, markers), -np.log(n))
    for k in range(frames):
        if k > 0:
            states = model.propagate(states, rng)
        positions = states[..., :2]
        log_lik = log_likelihood(k, positions)
        best = log_lik.max(axis=0)  # NaN or +-inf anywhere in a column shows here
        finite = np.isfinite(best)
        degenerate[k] = ~finite | (best < LOG_UNDERFLOW)
        if finite.all():
            log_weights += log_lik
        else:
            log_weights = np.where(finite, log_weights + log_lik, log_weights)
        log_weights, weights = normalise_log_weights(log_weights)
        ess[k] = 1.0 / np.einsum("nm,nm->m", weights, weights)
        estimates[k], covariances[k] = weighted_moments(positions, weights)
        hooks.observe(k, positions, weights)

        due = ess[k] < ess_fraction * n
        if due.any():
            ancestors = resample(weights, rng)
            if not due.all():
                ancestors = np.where(due, ancestors, identity)
            # Row-major flat index of (ancestor, marker): one take instead of 2-D fancy indexing.
            flat = (ancestors * markers + flat_offset).ravel()
            states = states.reshape(n * markers, -1).take(flat, axis=0).reshape(states.shape)
            log_weights[:, due] = -np.log(n)
            resampled[k] = due
        hooks.frame_done(k, frames)
    return FilterOutput(estimates, covariances, ess, resampled, degenerate)


def bootstrap(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Bootstrap SIR (algorithm 9): prior as proposal, resample every frame."""
    return run_particle_filter(problem, spec, rng, hooks, ess_fraction=np.inf)


def sis(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """SIS with adaptive resampling (algorithm 8): resample when ESS < ess_threshold * N."""
    return run_particle_filter(problem, spec, rng, hooks, ess_fraction=spec.ess_threshold)
