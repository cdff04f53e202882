"""One-dimensional nonlinear state-space models and their EKF, UKF and bootstrap filters.

A ``ScalarModel`` is, for k = 1..K::

    x_k = f(x_{k-1}, k) + w_k,  w_k ~ N(0, process_std²)
    y_k = h(x_k) + v_k,         v_k ~ N(0, noise_std²),     x_0 ~ N(prior_mean, prior_std²)

Every filter here runs R independent problems at once (observations ``(R, K)``, one column per
Monte Carlo repeat) and returns the posterior mean and variance after each y_k, ``(R, K)``.

- EKF: x̄ = f(x), P̄ = f'(x)² P + Q; H = h'(x̄), S = H² P̄ + R, K = P̄ H / S,
  x = x̄ + K (y - h(x̄)), P = (1 - K H)² P̄ + K² R (Joseph form).
- UKF: scaled sigma points (n = 1: x, x ± sqrt((1 + lambda) P)) through f for the prediction
  (plus Q), fresh sigma points of (x̄, P̄) through h for the update; weights as in
  ``engine.filters.unscented.merwe_weights``.
- Bootstrap SIR (algorithm 9): propagate through the prior, weight by the likelihood in the log
  domain, estimate the weighted mean, resample (multinomial) every step. Repeat r draws only
  from ``rngs[r]``, so its numbers do not depend on how many repeats run beside it.

Degenerate steps are flagged, never NaN: a Kalman update that is not finite or leaves P <= 0
keeps the prediction; a particle step whose every likelihood underflows is flagged (the log
domain still ranks the particles).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from engine.filters.unscented import merwe_weights
from engine.geometry import BoolArray, FloatArray
from engine.resampling import exponential_spacings, inverse_cdf

ScalarMap = Callable[[FloatArray, int], FloatArray]


@dataclass(frozen=True)
class ScalarModel:
    """x_k = transition(x_{k-1}, k) + N(0, process_std²), y_k = measurement(x_k) + N(0,
    noise_std²), x_0 ~ N(prior_mean, prior_std²); ``state_bound``: |x_k| stays (with
    overwhelming probability) below it (the grid filter's range)."""

    transition: ScalarMap
    transition_slope: ScalarMap
    measurement: Callable[[FloatArray], FloatArray]
    measurement_slope: Callable[[FloatArray], FloatArray]
    process_std: float
    noise_std: float
    prior_mean: float
    prior_std: float
    state_bound: float


@dataclass(frozen=True)
class ScalarEstimates:
    """Posterior means and variances ``(R, K)``, and steps flagged degenerate ``(R, K)``."""

    means: FloatArray
    variances: FloatArray
    degenerate: BoolArray


def _accept(
    x_pred: FloatArray, P_pred: FloatArray, x_new: FloatArray, P_new: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The update where finite with P > 0, else the prediction (flagged)."""
    good = np.isfinite(x_new) & np.isfinite(P_new) & (P_new > 0.0)
    return np.where(good, x_new, x_pred), np.where(good, P_new, P_pred), ~good


def scalar_ekf(model: ScalarModel, observations: FloatArray) -> ScalarEstimates:
    """Extended Kalman filter on R problems at once (observations ``(R, K)``)."""
    repeats, steps = observations.shape
    x = np.full(repeats, model.prior_mean)
    P = np.full(repeats, model.prior_std**2)
    Q, R = model.process_std**2, model.noise_std**2
    means, variances = np.empty((repeats, steps)), np.empty((repeats, steps))
    degenerate = np.zeros((repeats, steps), dtype=bool)
    for k in range(1, steps + 1):
        F = model.transition_slope(x, k)
        x = model.transition(x, k)
        P = F * F * P + Q
        H = model.measurement_slope(x)
        S = H * H * P + R
        K = P * H / S
        x_new = x + K * (observations[:, k - 1] - model.measurement(x))
        P_new = (1.0 - K * H) ** 2 * P + K * K * R
        x, P, degenerate[:, k - 1] = _accept(x, P, x_new, P_new)
        means[:, k - 1], variances[:, k - 1] = x, P
    return ScalarEstimates(means, variances, degenerate)


def _scalar_sigmas(x: FloatArray, P: FloatArray, lam: float) -> FloatArray:
    spread = np.sqrt((1.0 + lam) * P)
    return np.stack([x, x + spread, x - spread])  # (3, R)


def scalar_ukf(
    model: ScalarModel, observations: FloatArray, alpha: float = 1e-3, beta: float = 2.0,
    kappa: float = 0.0,
) -> ScalarEstimates:
    """Unscented Kalman filter on R problems at once (observations ``(R, K)``)."""
    repeats, steps = observations.shape
    Wm, Wc, lam = merwe_weights(1, alpha, beta, kappa)
    x = np.full(repeats, model.prior_mean)
    P = np.full(repeats, model.prior_std**2)
    Q, R = model.process_std**2, model.noise_std**2
    means, variances = np.empty((repeats, steps)), np.empty((repeats, steps))
    degenerate = np.zeros((repeats, steps), dtype=bool)
    for k in range(1, steps + 1):
        fx = model.transition(_scalar_sigmas(x, P, lam), k)
        x = Wm @ fx
        P = Wc @ (fx - x) ** 2 + Q
        X = _scalar_sigmas(x, P, lam)
        Z = model.measurement(X)
        z = Wm @ Z
        S = Wc @ (Z - z) ** 2 + R
        Pxz = Wc @ ((X - x) * (Z - z))
        K = Pxz / S
        x_new = x + K * (observations[:, k - 1] - z)
        P_new = P - K * K * S
        x, P, degenerate[:, k - 1] = _accept(x, P, x_new, P_new)
        means[:, k - 1], variances[:, k - 1] = x, P
    return ScalarEstimates(means, variances, degenerate)


def scalar_bootstrap(
    model: ScalarModel, observations: FloatArray, particles: int, rngs: list[np.random.Generator]
) -> ScalarEstimates:
    """Bootstrap SIR with multinomial resampling every step; one Generator per repeat."""
    repeats, steps = observations.shape
    means, variances = np.empty((repeats, steps)), np.empty((repeats, steps))
    degenerate = np.zeros((repeats, steps), dtype=bool)

    def normals() -> FloatArray:
        return np.stack([g.standard_normal(particles) for g in rngs], axis=1)

    x = model.prior_mean + model.prior_std * normals()  # (N, R)
    floor = float(np.log(np.finfo(float).tiny))
    for k in range(1, steps + 1):
        x = model.transition(x, k) + model.process_std * normals()
        innovation = (observations[:, k - 1] - model.measurement(x)) / model.noise_std
        log_w = -0.5 * innovation * innovation
        degenerate[:, k - 1] = log_w.max(axis=0) < floor
        log_w -= logsumexp(log_w, axis=0)
        w = np.exp(log_w)
        means[:, k - 1] = np.einsum("nr,nr->r", w, x)
        variances[:, k - 1] = np.einsum("nr,nr->r", w, (x - means[:, k - 1]) ** 2)
        # column r's sorted uniforms from rngs[r]
        uniforms = np.hstack([exponential_spacings(particles, 1, g) for g in rngs])
        x = x[inverse_cdf(w, uniforms), np.arange(repeats)]
    return ScalarEstimates(means, variances, degenerate)
