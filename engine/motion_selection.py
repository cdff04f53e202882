"""The per-marker motion model and its noise level chosen by the data: empirical Bayes.

A Kalman filter's prediction-error decomposition gives the marginal likelihood of the
measurements under a motion model theta (Shumway & Stoffer 1982; Särkkä 2013, "Bayesian
Filtering and Smoothing", ch. 12)::

    log p(z_1:T | theta) = sum_k log N(v_k; 0, S_k),   v_k = z_k - h(x̄_k),  S_k = H P̄_k Hᵀ + R

(v_k, S_k the innovation and its covariance of frame k against the prediction x̄_k, P̄_k).
``select_motion`` evaluates it for every candidate of ``candidates()`` -- random walks of
``RANDOM_WALK_FACTORS`` x ``RANDOM_WALK_SPEED_3D_M_S`` x the frame period per frame and
constant velocity at the white-noise accelerations ``CV_ACCELERATIONS_M_S2`` and the
integrated Ornstein-Uhlenbeck velocity (mean-reverting to zero, ``engine.motion_models.
OrnsteinUhlenbeck``) at the time constants ``OU_TIME_CONSTANTS_S`` x stationary velocity stds
``OU_VELOCITY_STDS_M_S`` (log grids: the choice is known to within one grid step, a factor
sqrt(2) in the step, 300^(1/12) = 1.61 in the acceleration, 1.78 in the velocity std) -- the
Ornstein-Uhlenbeck candidates keep a marker that no camera sees for seconds near where it was
lost (its position variance grows like t, not t^3, and its mean stops after the time
constant), where constant velocity dead-reckons it away -- sums it over the markers and
returns the maximum: one motion model for every marker of the run (``MotionSelection.spec``),
which the method, its smoother, its consistency test and the PCRB then all use.

Sum over markers, not one choice per marker: the markers of a capture share the body's motion,
and one model keeps the run one spec (the smoother, the bound and the consistency test are
those of one model); per-marker choices were measured against it in
``bench/bench_single_camera.py`` (README, 3D capture).

Evaluators (``EVALUATORS``, the spec-free registry): ``ekf``, the extended Kalman filter on
the sensor's measurements (every camera, single-camera frames included; the innovation of its
first linearisation, at the prediction), and ``kf``, the exact linear Kalman filter on the
sensor's per-frame position fixes (``Sensor.position_fixes``: only the frames two cameras see).
Each runs every candidate of a model at once, stacked along the marker axis (G x M filters
advanced together). A masked camera row (``engine.filters.gaussian``) has innovation 0 and
variance 1: it adds nothing to the quadratic form nor to log det S, and its -log(2 pi) / 2 is
left out (only the used rows count), so the log-likelihoods are those of the measurements.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from engine.errors import Cancelled
from engine.filters.base import TrackingProblem
from engine.filters.gaussian import (
    gaussian_predict,
    lost_markers,
    masked_residual,
    measurement_rows,
    restart_lost,
    safe_cholesky,
    sensor_jacobian,
    sensor_update_inputs,
    symmetrise,
)
from engine.geometry import BoolArray, FloatArray
from engine.methods import CAPABILITIES
from engine.motion_models import MotionModel, motion_model_of
from engine.sensors.base import PositionFixes
from engine.spec import RANDOM_WALK_SPEED_3D_M_S, FilterSpec

RANDOM_WALK_FACTORS: tuple[float, ...] = tuple(2.0 ** (k / 2) for k in range(-4, 9))
"""Random-walk candidates: these multiples (0.25 .. 16, ratio sqrt(2): up to 32 m/s x the frame
period, for seed-cube-3d's 21 m/s, where 4 was the grid's edge) of the 3D default step
``RANDOM_WALK_SPEED_3D_M_S x frame_period_s``."""
CV_ACCELERATIONS_M_S2: tuple[float, ...] = tuple(float(a) for a in np.geomspace(1.0, 300.0, 13))
"""Constant-velocity candidates: white-noise acceleration std, 1 .. 300 m/s^2 (ratio 1.61)."""
OU_TIME_CONSTANTS_S: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0)
"""Ornstein-Uhlenbeck candidates: the velocity's reversion times (s), each with every level of
``OU_VELOCITY_STDS_M_S``."""
OU_VELOCITY_STDS_M_S: tuple[float, ...] = tuple(float(v) for v in np.geomspace(0.1, 10.0, 9))
"""Ornstein-Uhlenbeck candidates: the stationary velocity std, 0.1 .. 10 m/s (ratio 1.78)."""
LEVEL_FIELDS: dict[str, str] = {
    "random_walk": "process_noise_m",
    "constant_velocity": "accel_noise_m_s2",
    "ornstein_uhlenbeck": "velocity_std_m_s",
}
"""The FilterSpec field that holds each motion model's noise level."""
LEVEL_UNITS: dict[str, str] = {"random_walk": "m per frame", "constant_velocity": "m/s^2",
                               "ornstein_uhlenbeck": "m/s"}
TIME_CONSTANT_FIELD = "velocity_time_constant_s"
"""The FilterSpec field of an Ornstein-Uhlenbeck candidate's time constant."""
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Candidate:
    """A motion model and its noise level (``LEVEL_FIELDS[motion_model]``, in its unit), and
    for an Ornstein-Uhlenbeck model its time constant (``TIME_CONSTANT_FIELD``, s)."""

    motion_model: str
    level: float
    time_constant_s: float | None = None

    def fields(self) -> dict[str, Any]:
        """The FilterSpec fields that set it."""
        fields = {"motion_model": self.motion_model, LEVEL_FIELDS[self.motion_model]: self.level}
        if self.time_constant_s is not None:
            fields[TIME_CONSTANT_FIELD] = self.time_constant_s
        return fields

    @property
    def family(self) -> tuple[str, float | None]:
        """The candidates of one family share the transition F (stacked in one run)."""
        return self.motion_model, self.time_constant_s


SELECTABLE_MODELS: dict[str, tuple[str, ...]] = {
    "gaussian": ("random_walk", "constant_velocity", "ornstein_uhlenbeck"),
    "particle": ("random_walk",),
}
"""The motion models each method kind chooses among (``engine.methods`` kinds). The particle
methods choose a random-walk step only: at the low constant-velocity noise the data choose on
lab-8-cams the bootstrap filter (linearised proposal, 500 particles) went from 0.77 to 10.6 mm
worst-marker RMSE and its ESS / N from 1.00 to 0.19 (README, 3D capture)."""


def candidates(
    frame_period_s: float, models: tuple[str, ...] = SELECTABLE_MODELS["gaussian"]
) -> list[Candidate]:
    """The default candidates of ``models``: the random-walk grid, the constant-velocity grid,
    then the Ornstein-Uhlenbeck grid (time constant by time constant)."""
    step = RANDOM_WALK_SPEED_3D_M_S * frame_period_s
    every = [Candidate("random_walk", step * f) for f in RANDOM_WALK_FACTORS] + [
        Candidate("constant_velocity", a) for a in CV_ACCELERATIONS_M_S2
    ] + [
        Candidate("ornstein_uhlenbeck", v, tau)
        for tau in OU_TIME_CONSTANTS_S for v in OU_VELOCITY_STDS_M_S
    ]
    return [c for c in every if c.motion_model in models]


StopCheck = Callable[[], bool] | None
"""Checked after every frame (the service's cancel): true raises ``engine.Cancelled``."""
Step = Callable[[int, FloatArray, FloatArray], tuple[FloatArray, FloatArray, FloatArray]]
"""``step(k, x̄ (G M, D), P̄ (G M, D, D)) -> (x, P, log N(v_k; 0, S_k) (G M,))``."""


def _cholesky_logdet(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverses and log-determinants of stacked symmetric positive definite matrices
    ``(n, D, D)`` (``safe_cholesky``: one that is not is repaired, as the filters do)."""
    L, _ = safe_cholesky(M)
    logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
    L_inv = np.linalg.inv(L)
    return np.swapaxes(L_inv, -1, -2) @ L_inv, logdet


def information_update(
    x: FloatArray, P: FloatArray, H: FloatArray, v: FloatArray, weight: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The Kalman update with its innovation log-density, in D x D work instead of R x R:
    stacked predictions x̄ ``(n, D)``, P̄ = L Lᵀ ``(n, D, D)``, Jacobians H ``(n, R, D)``,
    innovations v ``(n, R)`` and inverse noise variances ``weight`` = diag W ``(n, R)`` (0 on a
    masked row, whose H and v are 0). With M = I + Lᵀ Hᵀ W H L (>= I) and b = Hᵀ W v::

        P = L M⁻¹ Lᵀ,  x = x̄ + P b
        log det S = log det R + log det M,  vᵀ S⁻¹ v = vᵀ W v - bᵀ P b  (S = H P̄ Hᵀ + R)
        log N(v; 0, S) = -(vᵀ S⁻¹ v + log det S + r log 2 pi) / 2

    (the matrix determinant and inversion lemmas; r the used rows; no inverse of P̄, and
    log det S >= log det R however P̄ is conditioned). A marker with no used row keeps its
    prediction and has log-density 0."""
    used = weight > 0.0
    seen = np.asarray(used.any(axis=-1))
    L, _ = safe_cholesky(P)
    HtW = np.swapaxes(H, -1, -2) * weight[:, None, :]
    b = np.einsum("ndr,nr->nd", HtW, v)
    Lt = np.swapaxes(L, -1, -2)
    M = symmetrise(np.eye(P.shape[-1]) + Lt @ (HtW @ H) @ L)
    M_inv, logdet_M = _cholesky_logdet(M)
    P_new = symmetrise(L @ M_inv @ Lt)
    x_new = x + np.einsum("nij,nj->ni", P_new, b)
    quad = np.maximum(np.einsum("nr,nr->n", weight * v, v)
                      - np.einsum("ni,nij,nj->n", b, P_new, b), 0.0)
    logdet_R = -np.log(np.where(used, weight, 1.0)).sum(axis=-1)
    value = -0.5 * (quad + logdet_R + logdet_M) - HALF_LOG_2PI * used.sum(axis=-1)
    return (np.where(seen[:, None], x_new, x), np.where(seen[:, None, None], P_new, P),
            np.where(seen, value, 0.0))


def _tile(values: NDArray[Any], copies: int) -> NDArray[Any]:
    """``(M, ...)`` -> ``(copies M, ...)``, copy-major (candidate g's markers at g M + m)."""
    return np.asarray(np.concatenate([values] * copies, axis=0))


def ekf_step(problem: TrackingProblem, copies: int) -> Step:
    """The EKF update (``engine.filters.extended``: one linearisation at the prediction, the
    cameras that see the marker stacked) of ``copies`` stacked copies of the markers, in
    information form, with its innovation's log-density."""
    sensor = problem.sensor
    variance = measurement_rows(sensor, sensor.noise_std) ** 2
    p = problem.dimension

    def step(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        z = _tile(problem.measured[k], copies)
        points = x[:, :p]
        used, _ = sensor_update_inputs(sensor, z, points)
        rows = measurement_rows(sensor, used)
        H = sensor_jacobian(sensor, points, used, x.shape[-1])
        v = masked_residual(sensor, z, sensor.project(points), used)
        return information_update(x, P, H, v, np.where(rows, 1.0 / variance, 0.0))

    return step


def kf_step(problem: TrackingProblem, copies: int, fixes: PositionFixes) -> Step:
    """The linear KF update on the position fixes (``engine.filters.kalman``: H = [I 0],
    each fix's covariance R_k) of ``copies`` stacked copies of the markers, with the fixes'
    innovation log-density log N(p_k - x̄_p; 0, P̄_pp + R_k)."""
    p = problem.dimension

    def step(k: int, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        valid = _tile(fixes.valid[k], copies)
        if not valid.any():
            return x, P, np.zeros(x.shape[0])
        R = np.where(valid[:, None, None], _tile(fixes.covariances_m2[k], copies), np.eye(p))
        v = np.where(valid[:, None], _tile(fixes.points_m[k], copies) - x[:, :p], 0.0)
        S_inv, logdet_S = _cholesky_logdet(P[:, :p, :p] + R)
        PHt = P[:, :, :p]
        K = PHt @ S_inv
        x_new = x + np.einsum("ndp,np->nd", K, v)
        P_new = symmetrise(P - K @ np.swapaxes(PHt, -1, -2))
        value = -0.5 * (np.einsum("ni,nij,nj->n", v, S_inv, v) + logdet_S) - HALF_LOG_2PI * p
        return (np.where(valid[:, None], x_new, x), np.where(valid[:, None, None], P_new, P),
                np.where(valid, value, 0.0))

    return step


@dataclass(frozen=True)
class StackedRun:
    """Per candidate and marker: the log-likelihood ``(G, M)`` and the filtered positions
    ``(G, T, M, D)`` of the evaluator's filter under each candidate."""

    log_likelihood: FloatArray
    estimates_m: FloatArray


def stacked_filter(
    problem: TrackingProblem, models: list[MotionModel], prior_std_m: float, evaluator: str,
    fixes: PositionFixes | None = None, should_stop: StopCheck = None,
) -> StackedRun:
    """Run the evaluator's filter under every model of one family at once (the same F; each
    its Q and P0), markers stacked per model, as ``engine.filters.gaussian.
    run_gaussian_filter`` runs one: predict (not at frame 0), restart a lost marker, update;
    accumulating each marker's innovation log-densities."""
    frames, markers, _ = problem.shape
    g, p = len(models), problem.dimension
    F = np.asarray(models[0].transition(), dtype=float)
    Q = np.repeat(np.stack([np.asarray(m.process_covariance(), dtype=float) for m in models]),
                  markers, axis=0)
    P0 = np.repeat(np.stack([np.asarray(m.prior_covariance(prior_std_m), dtype=float)
                             for m in models]), markers, axis=0)
    x = np.zeros((g * markers, F.shape[0]))
    x[:, :p] = _tile(problem.prior_mean_m, g)
    P = P0.copy()
    if fixes is None and evaluator == "kf":
        fixes = problem.sensor.position_fixes(problem.measured)
    step = ekf_step(problem, g) if evaluator == "ekf" else kf_step(problem, g, fixes)  # type: ignore[arg-type]
    total = np.zeros(g * markers)
    estimates = np.empty((frames, g * markers, p))
    for k in range(frames):
        if k > 0:
            x, P = gaussian_predict(x, P, F, Q)
        z = _tile(problem.measured[k], g)
        lost = lost_markers(problem.sensor, z, x[:, :p])
        if lost.any():
            if fixes is None:
                fixes = problem.sensor.position_fixes(problem.measured)
            x, P, _ = _restart(x, P, lost, fixes, k, g, P0)
        x, P, log_density = step(k, x, P)
        total += log_density
        estimates[k] = x[:, :p]
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped while selecting the motion model, at frame {k + 1}")
    return StackedRun(
        log_likelihood=total.reshape(g, markers),
        estimates_m=np.moveaxis(estimates.reshape(frames, g, markers, p), 1, 0),
    )


def _restart(
    x: FloatArray, P: FloatArray, lost: BoolArray, fixes: PositionFixes, k: int, g: int,
    P0: FloatArray,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """``restart_lost`` with per-row prior covariances (each candidate its P0)."""
    restart = lost & _tile(fixes.valid[k], g)
    x, _, restart = restart_lost(x, P, restart, _tile(fixes.points_m[k], g), P0[0])
    P = np.where(restart[:, None, None], P0, P)
    return x, P, restart


EVALUATORS: dict[str, str] = {
    "ekf": "extended Kalman filter on the measurements (every camera; innovation at the "
    "prediction)",
    "kf": "linear Kalman filter on the per-frame position fixes (frames two cameras see)",
}
"""The evaluators of the marginal likelihood (``stacked_filter``'s ``evaluator``)."""
DEFAULT_EVALUATOR = "kf"
"""The cheaper evaluator (about one EKF run of the method on lab-8-cams, against 3-4 for the
``ekf`` one; both chose the same level on the presets, ``bench/bench_single_camera.py``); a
capture without any position fix (no frame that two cameras see) falls back on ``ekf``."""


@dataclass(frozen=True)
class MotionSelection:
    """The candidates' log-likelihoods ``(G, M)`` (nats, per marker), which one was chosen
    (summed over markers), the spec to run, and the cost."""

    candidates: list[Candidate]
    log_likelihood: FloatArray
    chosen: int
    spec: FilterSpec
    evaluator: str
    runtime_s: float

    @property
    def totals(self) -> FloatArray:
        """Per candidate: the log-likelihood summed over markers ``(G,)``."""
        return np.asarray(self.log_likelihood.sum(axis=1))

    def per_marker_choice(self) -> list[Candidate]:
        """Each marker's own maximum (for comparison; the run uses ``chosen`` for all)."""
        return [self.candidates[int(i)] for i in np.argmax(self.log_likelihood, axis=0)]

    def at_grid_edge(self) -> bool:
        """The chosen level is the smallest or the largest of its model's candidates (the
        maximum may lie beyond the grid)."""
        chosen = self.candidates[self.chosen]
        levels = [c.level for c in self.candidates if c.family == chosen.family]
        return chosen.level in (min(levels), max(levels))

    def info(self) -> dict[str, Any]:
        """``RunSummary.motion_selection`` (``engine.summary.MotionSelectionInfo``)."""
        chosen = self.candidates[self.chosen]
        totals = self.totals
        return {
            "evaluator": self.evaluator,
            "pooling": "sum over markers",
            "motion_model": chosen.motion_model,
            "level": chosen.level,
            "level_field": LEVEL_FIELDS[chosen.motion_model],
            "level_unit": LEVEL_UNITS[chosen.motion_model],
            "time_constant_s": chosen.time_constant_s,
            "at_grid_edge": self.at_grid_edge(),
            "runtime_s": self.runtime_s,
            "candidates": [
                {"motion_model": c.motion_model, "level": c.level,
                 "time_constant_s": c.time_constant_s,
                 "log_likelihood": float(totals[i]) if np.isfinite(totals[i]) else None}
                for i, c in enumerate(self.candidates)
            ],
        }


def evaluate(
    problem: TrackingProblem, spec: FilterSpec, options: list[Candidate],
    evaluator: str = DEFAULT_EVALUATOR, fixes: PositionFixes | None = None,
    should_stop: StopCheck = None,
) -> FloatArray:
    """The log-likelihood ``(G, M)`` of each candidate (``options``) per marker under the
    evaluator's filter; the spec gives the priors (``prior_std_m``, ``prior_velocity_std_m_s``);
    ``fixes``: the problem's position fixes, if computed already."""
    if evaluator not in EVALUATORS:
        raise ValueError(f"unknown evaluator {evaluator!r}; expected one of {list(EVALUATORS)}")
    out = np.empty((len(options), problem.shape[1]))
    if fixes is None and evaluator == "kf":
        fixes = problem.sensor.position_fixes(problem.measured)
    for family in dict.fromkeys(c.family for c in options):
        index = [i for i, c in enumerate(options) if c.family == family]
        models = [
            motion_model_of(spec.model_copy(update=options[i].fields()), problem.frame_period_s,
                            problem.dimension)
            for i in index
        ]
        run = stacked_filter(problem, models, spec.prior_std_m, evaluator, fixes, should_stop)
        out[index] = run.log_likelihood
    return out


def select_motion(
    problem: TrackingProblem, spec: FilterSpec, options: list[Candidate] | None = None,
    evaluator: str = DEFAULT_EVALUATOR, should_stop: StopCheck = None,
) -> MotionSelection:
    """The candidate of greatest marginal likelihood (summed over markers) and the spec with
    its motion fields set (``motion_noise`` kept: the run says it selected them)."""
    started = time.perf_counter()
    if options is None:
        kind = CAPABILITIES[spec.method].kind
        options = candidates(problem.frame_period_s, SELECTABLE_MODELS[kind])
    fixes = problem.sensor.position_fixes(problem.measured) if evaluator == "kf" else None
    if fixes is not None and not fixes.valid.any():
        evaluator = "ekf"  # no frame two cameras see: the fixes carry no information
    table = evaluate(problem, spec, options, evaluator, fixes, should_stop)
    totals = table.sum(axis=1)
    chosen = int(np.argmax(np.where(np.isfinite(totals), totals, -np.inf)))
    chosen_spec = spec.model_copy(update=options[chosen].fields())
    return MotionSelection(
        candidates=list(options), log_likelihood=table, chosen=chosen, spec=chosen_spec,
        evaluator=evaluator, runtime_s=time.perf_counter() - started,
    )
