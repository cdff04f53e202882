"""Sequential importance sampling with resampling (the thesis' algorithms 8 and 9), and the
regularised particle filter (Musso, Oudjane & Le Gland 2001).

One independent filter per marker, all advanced together: states ``(N, M, D)``, log-weights
``(N, M)``. Only the current frame's particles are kept. ``MarkerClouds`` advances the filters
of a set of markers one frame at a time, so that other filters (the rigid-body filter) can
track some markers with it and the rest otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.likelihood import bearing_log_likelihood
from engine.geometry import BoolArray, FloatArray
from engine.motion_models import MOTION_MODELS
from engine.resampling import RESAMPLERS
from engine.spec import FilterSpec

LOG_UNDERFLOW = float(np.log(np.finfo(float).tiny))
"""Below this log-likelihood a weight underflows to zero in the linear domain."""

LogLikelihood = Callable[[int, FloatArray], FloatArray]
"""``log_likelihood(k, positions (N, M', 2)) -> (N, M')`` for the markers a cloud tracks."""


def weighted_moments(positions_m: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Posterior mean ``(M, 2)`` and covariance ``(M, 2, 2)`` of a weighted cloud ``(N, M, 2)``.

    mu = sum_i w_i x_i, Sigma = sum_i w_i (x_i - mu)(x_i - mu)^T.
    """
    markers = positions_m.shape[1]
    mean, cov = np.empty((markers, 2)), np.empty((markers, 2, 2))
    _weighted_moments(positions_m, weights, mean, cov)
    return mean, cov


@kernel
def _weighted_moments(
    positions_m: FloatArray, weights: FloatArray, mean: FloatArray, cov: FloatArray
) -> None:
    """One pass: sums of w x, w y, w x^2, w x y, w y^2 per marker, then
    Sigma = E[x x^T] - mu mu^T (positions are metres from the origin and spreads are >= 1e-6 m,
    far from float64 cancellation)."""
    n, markers = weights.shape
    sums = np.zeros((markers, 5))
    for i in range(n):
        for m in range(markers):
            w, x, y = weights[i, m], positions_m[i, m, 0], positions_m[i, m, 1]
            wx, wy = w * x, w * y
            sums[m, 0] += wx
            sums[m, 1] += wy
            sums[m, 2] += wx * x
            sums[m, 3] += wx * y
            sums[m, 4] += wy * y
    for m in range(markers):
        mx, my = sums[m, 0], sums[m, 1]
        mean[m, 0], mean[m, 1] = mx, my
        cov[m, 0, 0] = sums[m, 2] - mx * mx
        cov[m, 0, 1] = cov[m, 1, 0] = sums[m, 3] - mx * my
        cov[m, 1, 1] = sums[m, 4] - my * my


def normalise_log_weights(log_weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Log-weights minus their log-sum-exp per column, and the linear weights ``(N, M)``.

    l_i - L with L = max_j l_j + log sum_j exp(l_j - max_j l_j); w_i = exp(l_i - L). Columns
    must hold a finite maximum (the filters skip an update that would break that).
    """
    shifted = np.empty(log_weights.shape)
    _subtract_column_max(log_weights, shifted)
    weights = np.exp(shifted)  # numpy's exp is vectorised, a compiled loop's is not
    _normalise_columns(weights, shifted)
    return shifted, weights


@kernel
def column_max(values: FloatArray) -> FloatArray:
    """max over axis 0 of ``(N, M)`` values: ``(M,)``; NaN if a column holds one."""
    n, markers = values.shape
    peak = np.full(markers, -np.inf)
    for i in range(n):
        for m in range(markers):
            v = values[i, m]
            if v > peak[m] or math.isnan(v):  # once NaN, no comparison replaces it
                peak[m] = v
    return peak


@kernel
def _subtract_column_max(values: FloatArray, out: FloatArray) -> None:
    """out[:, m] = values[:, m] - max(values[:, m])."""
    n, markers = values.shape
    peak = column_max(values)
    for i in range(n):
        for m in range(markers):
            out[i, m] = values[i, m] - peak[m]


@kernel
def _normalise_columns(weights: FloatArray, log_weights: FloatArray) -> None:
    """In place, S_m = sum_i w_im: w_im <- w_im / S_m and l_im <- l_im - log S_m."""
    n, markers = weights.shape
    total = np.zeros(markers)
    for i in range(n):
        for m in range(markers):
            total[m] += weights[i, m]
    inverse, log_total = 1.0 / total, np.log(total)
    for i in range(n):
        for m in range(markers):
            weights[i, m] *= inverse[m]
            log_weights[i, m] -= log_total[m]


def effective_sample_size(weights: FloatArray) -> FloatArray:
    """ESS = 1 / sum_i w_i^2 per column of normalised weights ``(N, M)``: ``(M,)``."""
    ess: FloatArray = 1.0 / np.einsum("nm,nm->m", weights, weights)
    return ess


def bearing_likelihood_of(problem: TrackingProblem, markers: NDArray[np.intp]) -> LogLikelihood:
    """The bearing log-likelihood of frame k's measurements of ``markers`` in ``problem``."""

    def log_likelihood(frame: int, positions_m: FloatArray) -> FloatArray:
        return bearing_log_likelihood(
            positions_m,
            problem.bearings_rad[frame, markers],
            problem.cameras_m,
            problem.noise_std_rad,
        )

    return log_likelihood


def gather_rows(states: FloatArray, ancestors: NDArray[np.intp]) -> FloatArray:
    """``states[ancestors[i, m], m]`` for ``(N, M, D)`` states and ``(N, M)`` ancestors."""
    out = np.empty_like(states)
    _gather_rows(states, ancestors, out)
    return out


@kernel
def _gather_rows(states: FloatArray, ancestors: NDArray[np.intp], out: FloatArray) -> None:
    n, markers, dim = states.shape
    for i in range(n):
        for m in range(markers):
            source = ancestors[i, m]
            for d in range(dim):
                out[i, m, d] = states[source, m, d]


def kernel_bandwidth(particles: int, dim: int) -> float:
    """Optimal bandwidth of the Gaussian kernel, h = (4 / (N (d + 2)))^(1 / (d + 4))."""
    return float((4.0 / (particles * (dim + 2))) ** (1.0 / (dim + 4)))


def regularise(
    resampled: FloatArray,
    states: FloatArray,
    weights: FloatArray,
    columns: BoolArray,
    scale: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Jitter the resampled columns by h A eps, eps ~ N(0, I), A A^T the weighted covariance of
    the cloud (``states``, ``weights``) they were drawn from: a draw from its Gaussian-kernel
    density estimate. D is small, so the D x D algebra is written out on ``(N, M)`` planes."""
    n, markers, d = states.shape
    weighted = weights[..., None] * states
    centred = states - weighted.sum(axis=0)
    cov = np.empty((markers, d, d))
    for i in range(d):
        wc = weights * centred[..., i]
        for j in range(i + 1):
            cov[:, i, j] = cov[:, j, i] = np.einsum("nm,nm->m", wc, centred[..., j])
    cov += 1e-12 * np.eye(d)  # a collapsed cloud has a singular covariance
    factor = np.linalg.cholesky(cov)  # (M, D, D), lower triangular
    h = scale * kernel_bandwidth(n, d)
    noise = rng.standard_normal(states.shape)
    out = resampled.copy()
    for i in range(d):
        jitter = factor[:, i, 0] * noise[..., 0]
        for j in range(1, i + 1):
            jitter += factor[:, i, j] * noise[..., j]
        out[..., i] += np.where(columns, h * jitter, 0.0)
    return out


@dataclass
class OutputBuffers:
    """Per-frame outputs for all M markers, filled column by column by the clouds."""

    estimates_m: FloatArray
    covariances_m2: FloatArray
    ess: FloatArray
    resampled: BoolArray
    degenerate: BoolArray

    @classmethod
    def allocate(cls, frames: int, markers: int) -> OutputBuffers:
        return cls(
            estimates_m=np.empty((frames, markers, 2)),
            covariances_m2=np.empty((frames, markers, 2, 2)),
            ess=np.empty((frames, markers)),
            resampled=np.zeros((frames, markers), dtype=bool),
            degenerate=np.zeros((frames, markers), dtype=bool),
        )

    def output(self) -> FilterOutput:
        return FilterOutput(
            self.estimates_m, self.covariances_m2, self.ess, self.resampled, self.degenerate
        )


@dataclass
class CloudHistory:
    """What the offline smoothers need of a cloud over all frames, stored compactly.

    states ``(T, N, K, D)`` float32: the filtered particles of frame k (after the update, before
    resampling); log_weights ``(T, N, K)`` float32: their normalised log-weights; parents
    ``(T, N, K)`` int32: particle i of frame k + 1 was propagated from particle
    ``parents[k, i]`` of frame k (the identity where the column did not resample). K columns are
    independent filters (markers, or the one pose of a rigid body). Only allocated when a
    smoother is requested: T N K (4 D + 8) bytes.
    """

    states: NDArray[np.float32]
    log_weights: NDArray[np.float32]
    parents: NDArray[np.int32]

    @classmethod
    def allocate(cls, frames: int, particles: int, columns: int, dim: int) -> CloudHistory:
        parents = np.empty((frames, particles, columns), dtype=np.int32)
        parents[:] = np.arange(particles, dtype=np.int32)[:, None]
        return cls(
            states=np.empty((frames, particles, columns, dim), dtype=np.float32),
            log_weights=np.empty((frames, particles, columns), dtype=np.float32),
            parents=parents,
        )

    @property
    def nbytes(self) -> int:
        """Memory held, in bytes."""
        return int(self.states.nbytes + self.log_weights.nbytes + self.parents.nbytes)


class Cloud(Protocol):
    """A set of particle filters over ``markers``, advanced one frame at a time."""

    markers: NDArray[np.intp]

    def step(self, frame: int, out: OutputBuffers) -> tuple[FloatArray, FloatArray]:
        """Advance to ``frame``, fill its outputs; return positions ``(N, M', 2)``, weights
        ``(N, M')`` of its markers."""
        ...


class MarkerClouds:
    """Independent SIS filters, one per marker of ``markers``.

    At frame k: propagate x_k ~ p(x_k | x_{k-1}) (the prior at k = 0), then
    log w_k = log w_{k-1} + log p(z_k | x_k), normalised by log-sum-exp; ESS = 1 / sum w^2;
    resample a marker's filter when its ESS < ess_fraction * N (``inf``: every frame). A marker
    whose every particle likelihood underflows is flagged degenerate; the log domain still
    ranks its particles, so no weight becomes NaN. A non-finite likelihood skips the update.
    With ``regularised``, resampled particles are jittered by the optimal Gaussian kernel.
    """

    def __init__(
        self,
        problem: TrackingProblem,
        spec: FilterSpec,
        rng: np.random.Generator,
        ess_fraction: float,
        markers: NDArray[np.intp] | None = None,
        log_likelihood: LogLikelihood | None = None,
        regularised: bool = False,
    ) -> None:
        self.markers = np.arange(problem.shape[1]) if markers is None else markers
        self.n = spec.particles
        self.spec, self.rng = spec, rng
        self.ess_fraction, self.regularised = ess_fraction, regularised
        self.model = MOTION_MODELS[spec.motion_model](spec, problem.frame_period_s)
        self.resample = RESAMPLERS[spec.resampling]
        self.log_likelihood = log_likelihood or bearing_likelihood_of(problem, self.markers)
        self.states = self.model.sample_prior(
            problem.prior_mean_m[self.markers], spec.prior_std_m, self.n, rng
        )
        self.log_weights = np.full((self.n, self.markers.size), -np.log(self.n))
        self.identity = np.arange(self.n)[:, None]
        self.history: CloudHistory | None = None  # set by a smoother before the first step

    def record_history(self, frames: int) -> CloudHistory:
        """Keep every frame's particles from now on (for an offline smoother)."""
        self.history = CloudHistory.allocate(
            frames, self.n, self.markers.size, self.model.state_dim
        )
        return self.history

    def step(self, frame: int, out: OutputBuffers) -> tuple[FloatArray, FloatArray]:
        cols = self.markers
        if frame > 0:
            self.states = self.model.propagate(self.states, self.rng)
        positions = self.states[..., :2]
        log_lik = self.log_likelihood(frame, positions)
        best = column_max(log_lik)  # NaN or +-inf anywhere in a column shows here
        finite = np.isfinite(best)
        out.degenerate[frame, cols] = ~finite | (best < LOG_UNDERFLOW)
        if finite.all():
            self.log_weights += log_lik
        else:
            self.log_weights = np.where(finite, self.log_weights + log_lik, self.log_weights)
        self.log_weights, weights = normalise_log_weights(self.log_weights)
        if self.history is not None:
            self.history.states[frame] = self.states
            self.history.log_weights[frame] = self.log_weights
        ess = effective_sample_size(weights)
        out.ess[frame, cols] = ess
        out.estimates_m[frame, cols], out.covariances_m2[frame, cols] = weighted_moments(
            positions, weights
        )
        # The posterior handed on is the weighted cloud before resampling. No copy: resampling
        # replaces self.states, and the next propagation runs after the observers have read it.
        snapshot = positions, weights

        due = ess < self.ess_fraction * self.n
        if due.any():
            ancestors = self.resample(weights, self.rng)
            if not due.all():
                ancestors = np.where(due, ancestors, self.identity)
            if self.history is not None:
                self.history.parents[frame] = ancestors
            resampled = gather_rows(self.states, ancestors)
            if self.regularised:
                resampled = regularise(
                    resampled, self.states, weights, due, self.spec.bandwidth_scale, self.rng
                )
            self.states = resampled
            self.log_weights[:, due] = -np.log(self.n)
            out.resampled[frame, cols] = due
        return snapshot


def run_clouds(
    clouds: Sequence[Cloud], problem: TrackingProblem, hooks: FilterHooks
) -> FilterOutput:
    """Advance every cloud frame by frame; observers see all M markers' posteriors at once."""
    frames, markers, _ = problem.shape
    out = OutputBuffers.allocate(frames, markers)
    single = len(clouds) == 1 and np.array_equal(clouds[0].markers, np.arange(markers))
    for k in range(frames):
        parts = [cloud.step(k, out) for cloud in clouds]
        if single:
            positions, weights = parts[0]
        else:
            n = parts[0][0].shape[0]
            positions, weights = np.empty((n, markers, 2)), np.empty((n, markers))
            for cloud, (p, w) in zip(clouds, parts, strict=True):
                positions[:, cloud.markers], weights[:, cloud.markers] = p, w
        hooks.observe(k, positions, weights)
        hooks.frame_done(k, frames)
    return out.output()


def run_particle_filter(
    problem: TrackingProblem,
    spec: FilterSpec,
    rng: np.random.Generator,
    hooks: FilterHooks,
    ess_fraction: float,
    log_likelihood: LogLikelihood | None = None,
    regularised: bool = False,
) -> FilterOutput:
    """Per-marker SIS resampling when ESS < ess_fraction * N (see ``MarkerClouds``).

    ``log_likelihood(k, positions (N, M, 2)) -> (N, M)`` defaults to the bearing likelihood of
    ``problem``; passing another measurement model reuses the same filter (the tests do, with a
    linear-Gaussian one, against an exact Kalman filter).
    """
    cloud = MarkerClouds(
        problem, spec, rng, ess_fraction, log_likelihood=log_likelihood, regularised=regularised
    )
    return run_clouds([cloud], problem, hooks)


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


def regularized(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Regularised particle filter: bootstrap SIR whose resampled particles are drawn from
    the Gaussian-kernel density estimate of the posterior instead of its atoms, with the
    optimal bandwidth h (``kernel_bandwidth``) times ``bandwidth_scale``, shaped by the
    weighted empirical covariance (Musso, Oudjane & Le Gland 2001)."""
    return run_particle_filter(problem, spec, rng, hooks, ess_fraction=np.inf, regularised=True)
