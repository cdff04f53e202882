"""Offline smoothers: every frame's estimate from the measurements before AND after it.

Motion capture is post-processed, so p(x_k | z_{0:T-1}) is the posterior to report. Three
smoothers run after the forward filter (selected by ``FilterSpec.smoother``):

``ffbsi`` — forward filtering, backward simulation (Godsill, Doucet & West 2004), particle methods.
The forward filter records its weighted clouds {x_k^i, w_k^i} (``CloudHistory``); S backward
trajectories are drawn by x̃_{T-1} ~ sum_i w_{T-1}^i delta(x_{T-1}^i), then for k = T-2 .. 0

    P(x̃_k = x_k^i | x̃_{k+1}) ∝ w_k^i f(x̃_{k+1} | x_k^i),  f = N(x̃_{k+1}; F x_k^i, Q_b).

'exact' evaluates all N candidates (O(N S) per frame and column). 'rejection' (Douc, Garivier,
Moulines & Olsson 2011) proposes i ~ w_k and accepts with probability
f / sup f = exp(-d²/2), d² = |L⁻¹(x̃_{k+1} - F x_k^i)|², L Lᵀ = Q_b: exact draws in O(S) expected
proposals when the kernel is not too peaked. A trajectory not accepted after ``ffbsi_tries``
proposals falls back on a Metropolis-Hastings chain targeting the same kernel, started at the
forward ancestor of x̃_{k+1} (Bunch & Godsill 2013), with independent proposals i ~ w_k accepted
with probability min(1, f(x̃_{k+1} | x_k^i) / f(x̃_{k+1} | x_k^cur)). The summary reports the
fraction of exact draws. The smoothed estimate and covariance are the mean and covariance of the
S trajectories' positions.

(F, Q_b) is the cloud's ``backward_kernel()``, from its motion model (``engine.motion_models``:
``transition()``, ``backward_covariance()``). Q_b is the model's process covariance; where that is
singular (the piecewise-constant white-acceleration models of ``constant_velocity`` and the rigid
pose, whose Q has rank 1 per axis) the transition has no density, and the continuous white-noise
acceleration covariance with the same velocity variance is used instead: per axis
sigma_a² [[dt⁴/3, dt³/2], [dt³/2, dt²]].

``fixed_lag`` — x̂_k = sum_i w_{k+L}^i x_k^{a_k(i)}: the frame-(k+L) cloud's weights on the
frame-k ancestors of its particles, traced through the genealogy (the recorded parents); the
last L frames use the final cloud. O(T L N) index look-ups, no transition density needed.

``rts`` — Rauch-Tung-Striebel, for the Kalman family:
G_k = P_k Fᵀ P̄_{k+1}⁻¹, x^s_k = x_k + G_k (x^s_{k+1} - F x_k), P^s_k = P_k + G_k (P^s_{k+1} -
P̄_{k+1}) G_kᵀ, P̄_{k+1} = F P_k Fᵀ + Q. Under the random walk (F = I, state = position) it needs
only the filter's outputs. Under constant velocity the filter is re-run through the same update
functions with its full states (x, P) recorded.

Memory: the particle smoothers hold T N K (4 D + 8) bytes of history (float32 states and
log-weights, int32 parents; K columns = markers, or 1 per rigid pose); see ``memory_bytes`` in
the summary. Randomness: the smoother draws from a child Generator spawned from the filter's
after the forward pass, so the filtered numbers are bit-identical to a run without smoother.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.errors import Cancelled
from engine.filters import FILTERS, CloudBuilder, FilterMethod
from engine.filters.base import Cloud, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.collectors import CloudHistory, weighted_moments
from engine.filters.gaussian import GaussianUpdate, run_gaussian_filter
from engine.filters.particle import run_clouds
from engine.geometry import FloatArray
from engine.motion_models import motion_model_of
from engine.resampling import exponential_spacings, inverse_cdf
from engine.spec import FilterSpec

EXACT_PAIRS_LIMIT = 50_000
"""'auto' FFBSi uses the exact O(N S) draw while N S K stays at or below this."""
MAX_HISTORY_BYTES = 4_000_000_000
"""A particle smoother refuses a run whose recorded history would exceed this."""

IntArray = NDArray[np.intp]
StopCheck = Callable[[], bool] | None


def _check_stop(should_stop: StopCheck, frame: int) -> None:
    if should_stop is not None and should_stop():
        raise Cancelled(f"stopped while smoothing, at frame {frame + 1}")


@dataclass(frozen=True)
class SmoothedOutput:
    """Smoothed posterior mean ``(T, M, D)`` and covariance ``(T, M, D, D)``, and a JSON-ready
    description of the smoother (name, parameters, memory, exact-draw fraction)."""

    estimates_m: FloatArray
    covariances_m2: FloatArray
    info: dict[str, Any] = field(default_factory=dict)


def check_smoother(spec: FilterSpec, dimension: int = 2) -> None:
    """SpecError unless the spec's method supports its smoother (and its motion model) in a
    scene of D = ``dimension``."""
    FILTERS[spec.method].check_spec(spec, dimension)


def history_bytes(
    spec: FilterSpec, frames: int, markers: int, frame_period_s: float, dimension: int = 2
) -> int:
    """Bytes a particle smoother records: T N K (4 D + 8) per cloud (upper bound), D the
    largest state its clouds record for positions of ``dimension`` coordinates."""
    d = FILTERS[spec.method].history_dim(spec, markers, frame_period_s, dimension)
    return frames * spec.particles * markers * (4 * d + 8)


def trajectories_of(spec: FilterSpec) -> int:
    """S, the FFBSi backward trajectories."""
    if spec.smoother_trajectories is not None:
        return spec.smoother_trajectories
    return max(1, spec.particles // 10)


# ---------------------------------------------------------------------------------------------
# Particle methods: forward pass with history, then the backward pass.


def particle_record(spec: FilterSpec) -> tuple[FilterMethod, CloudBuilder]:
    """The spec's method record and its cloud builder (SpecError-free: ``check_smoother``
    refused a smoother the method does not support)."""
    record = FILTERS[spec.method]
    assert record.clouds is not None, f"{spec.method} builds no particle clouds"
    return record, record.clouds


def forward_with_history(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> tuple[FilterOutput, list[tuple[Cloud, CloudHistory]]]:
    """Run the particle filter from its record's clouds (same Generator use, so the forward
    pass is the filter itself), recording every cloud's history."""
    record, build = particle_record(spec)
    clouds = build(problem, spec, rng)
    frames = problem.shape[0]
    recorded = [(cloud, cloud.record_history(frames)) for cloud in clouds]
    output = record.finish(run_clouds(clouds, problem, hooks), clouds)
    return output, recorded


def _take(values: FloatArray, index: IntArray) -> FloatArray:
    """``values[index[s, k], k]`` for values ``(N, K, D)``: ``(S, K, D)`` (one flat take)."""
    n, k, d = values.shape
    flat = (index * k + np.arange(k)).ravel()
    return values.reshape(n * k, d).take(flat, axis=0).reshape(*index.shape, d)


def _proposals(weights: FloatArray, count: int, rng: np.random.Generator) -> IntArray:
    """``count`` i.i.d. draws per column ``(count, K)`` from weights ``(N, K)``: sorted uniforms
    (exponential spacings, merged in O(N + count)), then each column shuffled so that draw r of
    trajectory j is independent of j."""
    draws = inverse_cdf(weights, exponential_spacings(count, weights.shape[1], rng))
    shuffled: IntArray = rng.permuted(draws, axis=0)
    return shuffled


def _normalised_weights(log_weights: NDArray[np.float32]) -> FloatArray:
    w = np.exp(log_weights.astype(float) - log_weights.max(axis=0))
    normalised: FloatArray = w / w.sum(axis=0)
    return normalised


def ffbsi_indices(
    history: CloudHistory,
    F: FloatArray,
    Q: FloatArray,
    trajectories: int,
    algorithm: str,
    tries: int,
    rng: np.random.Generator,
    should_stop: StopCheck = None,
) -> tuple[IntArray, float]:
    """Particle indices ``(T, S, K)`` of S backward trajectories per column, and the fraction
    of backward draws that were exact (exact algorithm or accepted by rejection)."""
    frames, n, k_cols, _ = history.states.shape
    s = trajectories
    if algorithm == "auto":
        algorithm = "exact" if n * s * k_cols <= EXACT_PAIRS_LIMIT else "rejection"
    whiten = np.linalg.inv(np.linalg.cholesky(Q))  # L⁻¹
    predict_white = whiten @ F  # L⁻¹ F
    idx = np.empty((frames, s, k_cols), dtype=np.intp)
    w = _normalised_weights(history.log_weights[-1])
    idx[-1] = inverse_cdf(w, rng.random((s, k_cols)))
    exact_draws, total_draws = 0, 0
    for k in range(frames - 2, -1, -1):
        if k % 20 == 0:
            _check_stop(should_stop, k)
        nxt = _take(history.states[k + 1].astype(float), idx[k + 1])  # (S, K, D)
        z = nxt @ whiten.T
        y = history.states[k].astype(float) @ predict_white.T  # (N, K, D)
        w = _normalised_weights(history.log_weights[k])
        total_draws += s * k_cols
        if algorithm == "exact":
            zt, yt = z.transpose(1, 0, 2), y.transpose(1, 2, 0)  # (K, S, D), (K, D, N)
            log_p = np.matmul(zt, yt)  # z . y, then log w - |z - y|² / 2 up to a row constant
            log_p -= 0.5 * np.einsum("kdn,kdn->kn", yt, yt)[:, None, :]
            log_p += np.log(np.maximum(w, 1e-300)).T[:, None, :]
            log_p -= log_p.max(axis=2, keepdims=True)
            np.maximum(log_p, -700.0, out=log_p)  # exp stays normal (subnormals are slow)
            cdf = np.cumsum(np.exp(log_p, out=log_p), axis=2).reshape(k_cols * s, n)
            cdf /= cdf[:, -1:]
            cdf[:, -1] = 1.0
            rows = np.arange(k_cols * s)
            flat = np.searchsorted(
                (cdf + rows[:, None]).ravel(), rng.random(k_cols * s) + rows, side="right"
            )
            drawn = np.minimum(flat - rows * n, n - 1).reshape(k_cols, s)
            idx[k] = drawn.T
            exact_draws += s * k_cols
            continue
        # All proposals of the frame at once, i.i.d. from w_k: 2 x tries per trajectory.
        candidates = _proposals(w, 2 * tries * s, rng).reshape(2 * tries, s, k_cols)
        r = z[None] - _take(y, candidates.reshape(-1, k_cols)).reshape(2 * tries, s, k_cols, -1)
        d2 = np.einsum("rskd,rskd->rsk", r, r)
        log_u = np.log(rng.random((2 * tries, s, k_cols)))
        # Rejection: the first of the first `tries` proposals with log u < -d²/2 is exact.
        accepted = log_u[:tries] < -0.5 * d2[:tries]
        first = np.argmax(accepted, axis=0)
        exact = accepted.any(axis=0)
        choice = np.take_along_axis(candidates[:tries], first[None], axis=0)[0]
        exact_draws += int(exact.sum())
        if not exact.all():
            # Metropolis-Hastings from the forward ancestor, on the other `tries` proposals.
            current: IntArray = history.parents[k].astype(np.intp)[idx[k + 1], np.arange(k_cols)]
            rc = z - _take(y, current)
            d2_current = np.einsum("skd,skd->sk", rc, rc)
            for step in range(tries, 2 * tries):
                move = log_u[step] < -0.5 * (d2[step] - d2_current)
                current = np.where(move, candidates[step], current)
                d2_current = np.where(move, d2[step], d2_current)
            choice = np.where(exact, choice, current)
        idx[k] = choice
    return idx, exact_draws / max(total_draws, 1)


def fixed_lag_indices(history: CloudHistory, lag: int) -> tuple[NDArray[np.int32], IntArray]:
    """For every frame k: indices ``(T, N, K)`` into frame k's cloud of the ancestors of the
    particles of frame s_k = min(k + L, T - 1), and s_k ``(T,)`` (whose weights apply)."""
    frames = history.parents.shape[0]
    out = np.empty_like(history.parents)
    weight_frames = np.minimum(np.arange(frames) + lag, frames - 1)
    _trace_ancestors(history.parents, weight_frames, out)
    return out, weight_frames


@kernel
def _trace_ancestors(
    parents: NDArray[np.int32], weight_frames: IntArray, out: NDArray[np.int32]
) -> None:
    """out[k, i, j] = a_k, with a_{s_k} = i and a_f = parents[f, a_{f + 1}, j] going back from
    frame s_k to k (the genealogy, ``CloudHistory.parents``). One generation at a time over
    the whole ``(N, K)`` cloud, so that its lookups are independent of each other."""
    frames, n, columns = parents.shape
    for k in range(frames):
        current = out[k]
        for i in range(n):
            for j in range(columns):
                current[i, j] = i
        for f in range(weight_frames[k] - 1, k - 1, -1):
            generation = parents[f]
            for i in range(n):
                for j in range(columns):
                    current[i, j] = generation[current[i, j], j]


def smooth_particles(
    recorded: list[tuple[Cloud, CloudHistory]],
    problem: TrackingProblem,
    spec: FilterSpec,
    rng: np.random.Generator,
    should_stop: StopCheck = None,
) -> SmoothedOutput:
    """FFBSi or fixed-lag smoothing of the recorded clouds (see the module docstring);
    ``should_stop()`` is checked every 20 frames of the backward pass (raises Cancelled)."""
    frames, markers, _ = problem.shape
    d = problem.dimension
    estimates = np.empty((frames, markers, d))
    covariances = np.empty((frames, markers, d, d))
    memory = sum(h.nbytes for _, h in recorded)
    info: dict[str, Any] = {"smoother": spec.smoother, "memory_bytes": int(memory)}
    exact_fractions = []
    for cloud, history in recorded:
        cols = cloud.markers
        if spec.smoother == "ffbsi":
            F, Q = cloud.backward_kernel()
            s = trajectories_of(spec)
            idx, exact = ffbsi_indices(
                history, F, Q, s, spec.ffbsi_algorithm, spec.ffbsi_tries, rng, should_stop
            )
            exact_fractions.append(exact)
            uniform = np.full((s, cols.size), 1.0 / s)
            for k in range(frames):
                chosen = _take(history.states[k].astype(float), idx[k])
                estimates[k, cols], covariances[k, cols] = weighted_moments(
                    cloud.positions_of_states(chosen), uniform
                )
        else:
            _check_stop(should_stop, frames - 1)
            idx_lag, weight_frames = fixed_lag_indices(history, spec.smoother_lag_frames)
            for k in range(frames):
                chosen = _take(history.states[k].astype(float), idx_lag[k].astype(np.intp))
                w = _normalised_weights(history.log_weights[weight_frames[k]])
                positions = cloud.positions_of_states(chosen)
                weights = np.broadcast_to(w, positions.shape[:2]) if w.shape[1] == 1 else w
                estimates[k, cols], covariances[k, cols] = weighted_moments(positions, weights)
    if spec.smoother == "ffbsi":
        info |= {
            "trajectories": trajectories_of(spec),
            "algorithm": spec.ffbsi_algorithm,
            "exact_draw_fraction": float(np.mean(exact_fractions)),
        }
    else:
        info["lag_frames"] = spec.smoother_lag_frames
    return SmoothedOutput(estimates, covariances, info)


# ---------------------------------------------------------------------------------------------
# Kalman family: Rauch-Tung-Striebel.


def rts(
    x: FloatArray, P: FloatArray, F: FloatArray, Q: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """RTS smoothing of filtered means ``(T, M, D)`` and covariances ``(T, M, D, D)``."""
    xs, Ps = x.copy(), P.copy()
    for k in range(x.shape[0] - 2, -1, -1):
        P_pred = F @ P[k] @ F.T + Q
        G = np.swapaxes(np.linalg.solve(P_pred, F @ P[k]), -1, -2)  # P Fᵀ P̄⁻¹
        xs[k] = x[k] + np.einsum("mij,mj->mi", G, xs[k + 1] - x[k] @ F.T)
        Ps[k] = P[k] + G @ (Ps[k + 1] - P_pred) @ np.swapaxes(G, -1, -2)
        Ps[k] = 0.5 * (Ps[k] + np.swapaxes(Ps[k], -1, -2))
    return xs, Ps


def gaussian_update(problem: TrackingProblem, spec: FilterSpec) -> GaussianUpdate:
    """The per-frame update of the spec's Kalman-family method: its record's, the one its
    filter runs."""
    build = FILTERS[spec.method].update
    assert build is not None, f"{spec.method} has no Gaussian update"
    return build(problem, spec)


def gaussian_with_states(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> tuple[FilterOutput, FloatArray, FloatArray]:
    """Run a Kalman-family filter recording its full filtered states ``(T, M, D)``,
    ``(T, M, D, D)`` (for RTS under a model whose state is more than the position)."""
    update = gaussian_update(problem, spec)
    xs: list[FloatArray] = []
    Ps: list[FloatArray] = []

    def recording(k: int, x: FloatArray, P: FloatArray) -> tuple[Any, Any, Any]:
        x, P, bad = update(k, x, P)
        xs.append(np.array(x))
        Ps.append(np.array(P))
        return x, P, bad

    output = run_gaussian_filter(problem, spec, rng, hooks, recording)
    return output, np.stack(xs), np.stack(Ps)


def smooth_gaussian(
    output: FilterOutput,
    states: tuple[FloatArray, FloatArray] | None,
    problem: TrackingProblem,
    spec: FilterSpec,
) -> SmoothedOutput:
    """RTS from the filter's outputs (random walk: the state is the position) or from its
    recorded full states."""
    model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
    F = np.asarray(model.transition(), dtype=float)
    Q = np.asarray(model.process_covariance(), dtype=float)
    if states is None:
        x, P = output.estimates_m, output.covariances_m2
    else:
        x, P = states
    xs, Ps = rts(x, P, F, Q)
    info = {"smoother": "rts", "memory_bytes": int(x.nbytes + P.nbytes)}
    d = problem.dimension
    return SmoothedOutput(xs[..., :d].copy(), Ps[..., :d, :d].copy(), info)


# ---------------------------------------------------------------------------------------------


def filter_and_smooth(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> tuple[FilterOutput, SmoothedOutput, float, float]:
    """Forward filter then the spec's smoother: (filtered, smoothed, filter s, smoother s).

    The filtered output equals ``FILTERS[spec.method]``'s for the same Generator.
    """
    check_smoother(spec, problem.dimension)
    started = time.perf_counter()
    own_rts = FILTERS[spec.method].own_rts
    if spec.smoother == "rts" and own_rts is not None:
        output, smooth = own_rts(problem, spec, rng, hooks)
        filter_s = time.perf_counter() - started
        started = time.perf_counter()
        smoothed = SmoothedOutput(*smooth())
    elif spec.smoother == "rts":
        states = None
        model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
        if model.state_dim == problem.dimension:
            # The state is the position: the filter's outputs are all RTS needs.
            output = FILTERS[spec.method](problem, spec, rng, hooks)
        else:
            output, x, P = gaussian_with_states(problem, spec, rng, hooks)
            states = (x, P)
        filter_s = time.perf_counter() - started
        started = time.perf_counter()
        smoothed = smooth_gaussian(output, states, problem, spec)
    else:
        output, recorded = forward_with_history(problem, spec, rng, hooks)
        filter_s = time.perf_counter() - started
        started = time.perf_counter()
        (smoother_rng,) = rng.spawn(1)
        smoothed = smooth_particles(recorded, problem, spec, smoother_rng, hooks.should_stop)
    return output, smoothed, filter_s, time.perf_counter() - started
