"""Sequential importance sampling with resampling (the thesis' algorithms 8 and 9), and the
regularised particle filter (Musso, Oudjane & Le Gland 2001).

One independent filter per marker, all advanced together: states ``(N, M, D)``, log-weights
``(N, M)``. Only the current frame's particles are kept. ``MarkerClouds`` advances the filters
of a set of markers one frame at a time, so that other filters (the rigid-body filter) can
track some markers with it and the rest otherwise. What a step records (the run's outputs, a
smoother's history) is kept by the collectors of ``collectors.py``; ``reference.py`` is the
bootstrap step in plain numpy, the oracle this compiled path is tested against. Particles are
drawn from the motion model (the bootstrap proposal) or from the linearised optimal proposal,
which sees the frame's measurements (``proposals.py``; spec ``filter.proposal``, ``proposal_of``:
the bootstrap in planar scenes, the linearised proposal in 3D ones).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.filters.base import Cloud as Cloud  # re-exported
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.collectors import NO_HISTORY, CloudHistory, HistoryCollector, OutputBuffers
from engine.filters.collectors import weighted_moments as weighted_moments  # re-exported
from engine.filters.proposals import Linearization, LinearizedProposal, standard_normal
from engine.geometry import BoolArray, FloatArray
from engine.motion_models import MotionModel, RandomWalk, motion_model_of
from engine.resampling import RESAMPLERS
from engine.spec import FilterSpec

LOG_UNDERFLOW = float(np.log(np.finfo(float).tiny))
"""Below this log-likelihood a weight underflows to zero in the linear domain."""

LogLikelihood = Callable[[int, FloatArray], FloatArray]
"""``log_likelihood(k, positions (N, M', D)) -> (N, M')`` for the markers a cloud tracks."""

LINEARIZATION: Linearization = "mean"
"""Where the linearised proposal linearises the sensor (``engine.filters.proposals``): at each
marker's weighted mean prediction, one Jacobian per marker (``bench/bench_3d.py`` measures it
against one per particle: the same errors, a fraction of the time)."""


def normalise_log_weights(
    log_weights: FloatArray, floor: float | None = None
) -> tuple[FloatArray, FloatArray]:
    """Log-weights minus their log-sum-exp per column, and the linear weights ``(N, M)``.

    l_i - L with L = max_j l_j + log sum_j exp(l_j - max_j l_j); w_i = exp(l_i - L). Columns
    must hold a finite maximum (the filters skip an update that would break that).

    With ``floor`` (3D: ``NEGLIGIBLE_LOG_WEIGHT``), a weight whose l_i - max_j l_j is at or
    below it is exactly 0 (else only those exp underflows to 0).
    """
    floor = EXP_UNDERFLOW if floor is None else floor
    return _normalised(log_weights, column_max(log_weights), floor, np.empty(log_weights.shape))


def update_log_weights(
    log_weights: FloatArray, increments: FloatArray, floor: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(best, log-weights, weights): the increments' column max ``(M,)`` (NaN or +-inf
    anywhere in a column shows in it) and ``normalise_log_weights`` of log w + increment in
    the columns where best is finite (``add_usable``). The sum and both maxima in one pass
    (``_add_with_peaks``; at 50 000 particles each pass reads the arrays from memory), the
    same numbers as the separate passes. May update ``log_weights`` in place."""
    summed = np.empty(log_weights.shape)
    best, peak = _add_with_peaks(log_weights, increments, summed)
    usable = np.isfinite(best)
    if not usable.all():  # the columns skipped keep log w: the passes one by one
        log_weights = add_usable(log_weights, increments, usable)
        return best, *normalise_log_weights(log_weights, floor)
    return best, *_normalised(summed, peak, floor, summed)


def _normalised(
    log_weights: FloatArray, peak: FloatArray, floor: float, shifted: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``normalise_log_weights`` given the column maxima ``peak`` ``(M,)``, the log-weights
    written into ``shifted`` (which may be ``log_weights``)."""
    arguments = np.empty(log_weights.shape)
    _subtract_peak(log_weights, peak, shifted, arguments, floor)
    # numpy's exp is vectorised, a compiled loop's is not; but an argument whose exp underflows
    # takes its slow path (17x slower: most of a 3D bootstrap's weights underflow). So the
    # arguments at or below EXP_UNDERFLOW are replaced by 0 and their weights set to exactly 0
    # afterwards, as exp would give; the others are exponentiated as they were (numpy's exp is
    # elementwise: the same values).
    weights = np.exp(arguments, out=arguments)
    _zero_underflow_normalise_columns(weights, shifted, floor)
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


EXP_UNDERFLOW = -746.0
"""exp(x) is exactly 0 in float64 for every x at or below this (exp(-745.14) is already below
half the smallest subnormal)."""

NEGLIGIBLE_LOG_WEIGHT = -650.0
"""The 3D clouds' weight floor (``normalise_log_weights``): a particle whose weight is below
exp(-650) = 5e-283 of the best one's gets exactly 0, so that every weight left normalises to a
normal number (for N below 10^25), never to a subnormal one (below 2.2e-308). Subnormal
arithmetic is about 100x
slower on this processor, and a 3D bootstrap cloud holds about 1 % of them: the weighted moments
and the normalisation ran at half speed (lab-8-cams, 5000 particles: 0.20 -> 0.09 ms and 0.21
-> 0.14 ms a frame). What it changes: moments by less than N 5e-283 relative, and the chance
that resampling picks such a particle, below 10^-270 a frame. Planar clouds keep exp's own
underflow (their numbers bit for bit)."""


@kernel
def _add_with_peaks(
    log_weights: FloatArray, increments: FloatArray, out: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """out = log_weights + increments; returns ``column_max`` of the increments and of out."""
    n, markers = log_weights.shape
    best = np.full(markers, -np.inf)
    peak = np.full(markers, -np.inf)
    for i in range(n):
        for m in range(markers):
            increment = increments[i, m]
            total = log_weights[i, m] + increment
            out[i, m] = total
            if increment > best[m] or math.isnan(increment):  # as column_max
                best[m] = increment
            if total > peak[m] or math.isnan(total):
                peak[m] = total
    return best, peak


@kernel
def _subtract_peak(
    values: FloatArray, peak: FloatArray, out: FloatArray, arguments: FloatArray, floor: float
) -> None:
    """out[:, m] = values[:, m] - peak[m] (``out`` may be ``values``); ``arguments`` the same
    but 0 where ``out`` is at or below ``floor`` (exp of it is then fast and replaced by 0)."""
    n, markers = values.shape
    for i in range(n):
        for m in range(markers):
            shifted = values[i, m] - peak[m]
            out[i, m] = shifted
            arguments[i, m] = 0.0 if shifted <= floor else shifted


@kernel
def _zero_underflow_normalise_columns(
    weights: FloatArray, log_weights: FloatArray, floor: float
) -> None:
    """weights <- 0 where log_weights is at or below ``floor`` (``_subtract_column_max``
    exponentiated 0 there), then ``_normalise_columns``."""
    n, markers = weights.shape
    for i in range(n):
        for m in range(markers):
            if log_weights[i, m] <= floor:
                weights[i, m] = 0.0
    _normalise_columns(weights, log_weights)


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


def sensor_likelihood_of(problem: TrackingProblem, markers: NDArray[np.intp]) -> LogLikelihood:
    """The log-likelihood of frame k's measurements of ``markers`` under the problem's sensor
    (``problem.sensor.log_likelihood``)."""
    sensor = problem.sensor

    def log_likelihood(frame: int, positions_m: FloatArray) -> FloatArray:
        return sensor.log_likelihood(positions_m, problem.measured[frame, markers])

    return log_likelihood



def proposal_of(
    problem: TrackingProblem, spec: FilterSpec, model: MotionModel
) -> LinearizedProposal | None:
    """The spec's proposal on ``problem``: None for the bootstrap proposal (the motion model's
    prior), else the linearised optimal proposal of ``model`` and the problem's sensor.
    ``proposal`` 'auto' is the bootstrap in planar scenes (the thesis' filters, unchanged) and
    the linearised proposal in 3D ones."""
    kind = spec.proposal
    if kind == "auto":
        kind = "bootstrap" if problem.dimension == 2 else "linearized"
    if kind == "bootstrap":
        return None
    return LinearizedProposal.of(
        problem.sensor, model.transition(), model.process_covariance(), LINEARIZATION
    )


def gather_rows(
    states: FloatArray,
    ancestors: NDArray[np.intp],
    out: FloatArray | None = None,
    step_std_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """``states[ancestors[i, m], m]`` for ``(N, M, D)`` states and ``(N, M)`` ancestors (into
    ``out``, an array of the states' shape other than ``states``, if given).

    With ``rng``, every gathered row also takes a random-walk step, + step_std_m eps with eps
    drawn as ``rng.standard_normal(states.shape)`` draws (row-major), the same arithmetic as
    ``RandomWalk.propagate`` on the gathered array: the next frame's propagation in the same
    pass (``MarkerClouds.resample_columns``; at 50 000 particles the states outgrow the cache
    and a separate propagation is one more pass through memory)."""
    if out is None or out.shape != states.shape or out is states:
        out = np.empty_like(states)
    if rng is None:
        _gather_rows(states, ancestors, out)
    else:
        _gather_rows_stepped(states, ancestors, out, step_std_m, rng)
    return out


@kernel
def _gather_rows(states: FloatArray, ancestors: NDArray[np.intp], out: FloatArray) -> None:
    n, markers, dim = states.shape
    if dim == 3:  # written out: 3x faster than the loop over a dimension it does not know
        for i in range(n):
            for m in range(markers):
                source = ancestors[i, m]
                out[i, m, 0] = states[source, m, 0]
                out[i, m, 1] = states[source, m, 1]
                out[i, m, 2] = states[source, m, 2]
        return
    for i in range(n):
        for m in range(markers):
            source = ancestors[i, m]
            for d in range(dim):
                out[i, m, d] = states[source, m, d]


@kernel
def _gather_rows_stepped(
    states: FloatArray,
    ancestors: NDArray[np.intp],
    out: FloatArray,
    scale: float,
    rng: np.random.Generator,
) -> None:
    """``_gather_rows``, then out[i, m, d] += scale * eps_imd in row-major draw order."""
    n, markers, dim = states.shape
    if dim == 3:
        for i in range(n):
            for m in range(markers):
                source = ancestors[i, m]
                out[i, m, 0] = states[source, m, 0] + scale * rng.standard_normal()
                out[i, m, 1] = states[source, m, 1] + scale * rng.standard_normal()
                out[i, m, 2] = states[source, m, 2] + scale * rng.standard_normal()
        return
    for i in range(n):
        for m in range(markers):
            source = ancestors[i, m]
            for d in range(dim):
                out[i, m, d] = states[source, m, d] + scale * rng.standard_normal()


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
    shrink: bool = False,
) -> FloatArray:
    """Jitter the resampled columns by h A eps, eps ~ N(0, I), A A^T the weighted covariance of
    the cloud (``states``, ``weights``) they were drawn from: a draw from its Gaussian-kernel
    density estimate. D is small, so the D x D algebra is written out on ``(N, M)`` planes.

    With ``shrink`` (Liu & West 2001), x' = a x + (1 - a) mean + h A eps, a = sqrt(1 - h^2):
    the jittered cloud keeps the weighted mean and covariance (a^2 + h^2 = 1) instead of
    growing by (1 + h^2), which compounds where no measurement contracts the cloud."""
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
    noise = standard_normal(rng, states.shape)  # rng.standard_normal's numbers, compiled
    out = resampled.copy()
    if shrink:
        a = math.sqrt(max(0.0, 1.0 - h * h))
        mean = weighted.sum(axis=0)  # (M, D)
        out = np.where(columns[:, None], a * resampled + (1.0 - a) * mean, resampled)
    for i in range(d):
        jitter = factor[:, i, 0] * noise[..., 0]
        for j in range(1, i + 1):
            jitter += factor[:, i, j] * noise[..., j]
        out[..., i] += np.where(columns, h * jitter, 0.0)
    return out


class MarkerClouds:
    """Independent SIS filters, one per marker of ``markers``.

    At frame k: propagate x_k ~ p(x_k | x_{k-1}) (the prior at k = 0), then
    log w_k = log w_{k-1} + log p(z_k | x_k), normalised by log-sum-exp; ESS = 1 / sum w^2;
    with the linearised proposal (``proposal_of``), x_k is drawn from it instead and the
    increment is its predictive likelihood (``engine.filters.proposals``; at k = 0 from the
    prior updated by frame 0's measurements);
    resample a marker's filter when its ESS < ess_fraction * N (``inf``: every frame). A marker
    whose every particle likelihood underflows is flagged degenerate; the log domain still
    ranks its particles, so no weight becomes NaN. A non-finite likelihood skips the update.
    With ``regularised``, resampled particles are jittered by the optimal Gaussian kernel.
    A random walk's propagation of frame k + 1 is drawn in frame k's resampling pass
    (``walk_ahead``: the same numbers, one pass through the states fewer).
    The step hands the weighted cloud to its collectors (``OutputBuffers.collect``, and
    ``history.save`` once a smoother called ``record_history``); with ``ess_fraction`` inf,
    random-walk motion and multinomial resampling it is ``reference.bootstrap_step``.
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
        shrinkage = spec.kernel_shrinkage  # 'auto': Musso's kernel in the plane, Liu-West in 3D
        self.shrink = shrinkage == "liu_west" or (shrinkage == "auto" and problem.dimension != 2)
        self.model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
        self.resample = RESAMPLERS[spec.resampling]
        self.log_likelihood = log_likelihood or sensor_likelihood_of(problem, self.markers)
        self.problem = problem
        self.proposal = None if log_likelihood else proposal_of(problem, spec, self.model)
        if log_likelihood and spec.proposal == "linearized":
            raise ValueError("the linearized proposal needs the problem's sensor, not a "
                             "log-likelihood of its own")
        self.dimension = problem.dimension
        self.weight_floor = EXP_UNDERFLOW if self.dimension == 2 else NEGLIGIBLE_LOG_WEIGHT
        self.states = self.model.sample_prior(
            problem.prior_mean_m[self.markers], spec.prior_std_m, self.n, rng
        )
        self.log_weights = np.full((self.n, self.markers.size), -np.log(self.n))
        self.identity = np.arange(self.n)[:, None]
        # The states array the cloud dropped last (the posterior handed to the observers of
        # the frame before, read by them by now): the next draw or resampling writes into it
        # instead of a new array (at 50 000 particles fresh arrays cost page faults each frame)
        self.spare: FloatArray | None = None
        self.history: HistoryCollector = NO_HISTORY  # record_history, before the first step
        # A random walk as the proposal (the bootstrap), nothing drawn between the resampling
        # of frame k and the propagation of frame k + 1 (no jitter): the resampling's gather
        # propagates too (``gather_rows``, the same draws in the same order) and frame k + 1's
        # step skips its propagation
        walk = self.model if isinstance(self.model, RandomWalk) else None
        self.walk_ahead = walk if self.proposal is None and not regularised else None
        self.frames = problem.shape[0]
        self.propagated = False  # the states already hold the next frame's propagation

    def record_history(self, frames: int) -> CloudHistory:
        """Keep every frame's particles from now on (for an offline smoother)."""
        history = CloudHistory.allocate(frames, self.n, self.markers.size, self.model.state_dim)
        self.history = history
        return history

    def backward_kernel(self) -> tuple[FloatArray, FloatArray]:
        """(F, Q_b) of the per-marker motion model."""
        F = np.asarray(self.model.transition(), dtype=float)
        return F, np.asarray(self.model.backward_covariance(), dtype=float)

    def positions_of_states(self, states: FloatArray) -> FloatArray:
        """The position components of states ``(S, M', D)``."""
        return states[..., : self.dimension]

    def step(self, frame: int, out: OutputBuffers) -> tuple[FloatArray, FloatArray]:
        if self.proposal is not None:
            log_lik = self.propose(frame, self.proposal)
            positions = self.states[..., : self.dimension]
        else:
            if frame > 0 and not self.propagated:
                self.states = self.model.propagate(self.states, self.rng)
            self.propagated = False
            positions = self.states[..., : self.dimension]
            log_lik = self.log_likelihood(frame, positions)
        best, self.log_weights, weights = update_log_weights(
            self.log_weights, log_lik, self.weight_floor
        )
        ess = effective_sample_size(weights)
        due = ess < self.ess_fraction * self.n
        degenerate = ~np.isfinite(best) | (best < LOG_UNDERFLOW)
        out.collect(frame, self.markers, positions, weights, ess, due, degenerate)
        self.history.save(frame, self.states, self.log_weights)
        if due.any():
            self.resample_columns(frame, due, weights)
        # The posterior handed on is the weighted cloud before resampling. No copy: resampling
        # replaces self.states, and the next propagation runs after the observers have read it.
        return positions, weights

    def propose(self, frame: int, proposal: LinearizedProposal) -> FloatArray:
        """Draw frame k's states from the linearised proposal (at k = 0 from the prior
        N(prior mean, prior covariance) updated by the measurements); the log-weight increments
        ``(N, M')``."""
        measured = self.problem.measured[frame, self.markers]
        if frame == 0:
            mean = np.zeros((self.markers.size, self.model.state_dim))
            mean[:, : self.dimension] = self.problem.prior_mean_m[self.markers]
            cov = self.model.prior_covariance(self.spec.prior_std_m)
            self.states, increments = proposal.first(mean, cov, self.n, measured, self.rng)
        else:
            weights = np.exp(self.log_weights)
            previous = self.states
            self.states, increments = proposal.propose(
                previous, weights, measured, self.rng, out=self.spare
            )
            self.spare = previous
        return increments

    def resample_columns(self, frame: int, due: BoolArray, weights: FloatArray) -> None:
        """Resample the columns ``due`` (their weights become uniform); the others keep their
        particles. With ``regularised``, the resampled particles are jittered; with
        ``walk_ahead`` (before the last frame), every particle also takes frame k + 1's
        random-walk step."""
        ancestors = self.resample(weights, self.rng)
        if not due.all():
            ancestors = np.where(due, ancestors, self.identity)
        self.history.save_ancestors(frame, ancestors)
        walk = self.walk_ahead if frame + 1 < self.frames else None  # none after the last
        if walk is None:
            resampled = gather_rows(self.states, ancestors, out=self.spare)
        else:  # frame k + 1's propagation, drawn now: nothing draws in between
            resampled = gather_rows(
                self.states, ancestors, out=self.spare, step_std_m=walk.step_std_m, rng=self.rng
            )
        self.propagated = walk is not None
        if self.regularised:
            resampled = regularise(
                resampled, self.states, weights, due, self.spec.bandwidth_scale, self.rng,
                shrink=self.shrink,
            )
        self.spare, self.states = self.states, resampled
        if due.all():  # the bootstrap's every frame: 7x faster than the masked assignment
            self.log_weights.fill(-np.log(self.n))
        else:
            self.log_weights[:, due] = -np.log(self.n)


def add_usable(log_weights: FloatArray, log_lik: FloatArray, usable: BoolArray) -> FloatArray:
    """log w + log p(z | x) in the columns ``usable`` ``(M,)``; the others keep log w (a
    non-finite likelihood skips the update). May update ``log_weights`` in place."""
    if usable.all():
        log_weights += log_lik
        return log_weights
    return np.where(usable, log_weights + log_lik, log_weights)


def run_clouds(
    clouds: Sequence[Cloud], problem: TrackingProblem, hooks: FilterHooks
) -> FilterOutput:
    """Advance every cloud frame by frame; observers see all M markers' posteriors at once."""
    frames, markers, _ = problem.shape
    out = OutputBuffers.allocate(frames, markers, problem.dimension)
    single = len(clouds) == 1 and np.array_equal(clouds[0].markers, np.arange(markers))
    for k in range(frames):
        parts = [cloud.step(k, out) for cloud in clouds]
        if single:
            positions, weights = parts[0]
        else:
            n, d = parts[0][0].shape[0], parts[0][0].shape[-1]
            positions, weights = np.empty((n, markers, d)), np.empty((n, markers))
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

    ``log_likelihood(k, positions (N, M, D)) -> (N, M)`` defaults to the likelihood of
    ``problem``'s sensor; passing another measurement model reuses the same filter (the tests
    do, with a linear-Gaussian one, against an exact Kalman filter).
    """
    cloud = MarkerClouds(
        problem, spec, rng, ess_fraction, log_likelihood=log_likelihood, regularised=regularised
    )
    return run_clouds([cloud], problem, hooks)


def bootstrap_clouds(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> list[Cloud]:
    """The bootstrap filter's cloud: every marker, resampled every frame."""
    return [MarkerClouds(problem, spec, rng, np.inf)]


def sis_clouds(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> list[Cloud]:
    """The SIS filter's cloud: every marker, resampled when ESS < ess_threshold * N."""
    return [MarkerClouds(problem, spec, rng, spec.ess_threshold)]


def regularized_clouds(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> list[Cloud]:
    """The regularised filter's cloud: bootstrap, resampled particles jittered."""
    return [MarkerClouds(problem, spec, rng, np.inf, regularised=True)]


def bootstrap(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Bootstrap SIR (algorithm 9): prior as proposal, resample every frame."""
    return run_clouds(bootstrap_clouds(problem, spec, rng), problem, hooks)


def sis(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """SIS with adaptive resampling (algorithm 8): resample when ESS < ess_threshold * N."""
    return run_clouds(sis_clouds(problem, spec, rng), problem, hooks)


def regularized(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Regularised particle filter: bootstrap SIR whose resampled particles are drawn from
    the Gaussian-kernel density estimate of the posterior instead of its atoms, with the
    optimal bandwidth h (``kernel_bandwidth``) times ``bandwidth_scale``, shaped by the
    weighted empirical covariance (Musso, Oudjane & Le Gland 2001)."""
    return run_clouds(regularized_clouds(problem, spec, rng), problem, hooks)
