"""``smoother``, mocap-pf's own gap repair: a linear-Gaussian model of each marker given the
others, whose noise comes from the data, and the posterior mean and std of every filled sample.

For marker m in a gap segment with donors D (``engine.repair.gaps``), per axis k,

    y_k(t) = f_k(t) + e_k(t) + v_k(t),

- ``f`` the *mean model*: the marker predicted from its donors in the same frame, either the
  rigid-body motion of its cluster (``baselines.rigid_predict``: Kabsch; the clusters given,
  or found by ``engine.repair.clusters.detect_clusters`` for ``clusters=None``) or the
  weighted PCA of the marker intercorrelations (``baselines.pca_predict_with``), whichever
  predicts held-out blocks of the training frames better (blocked cross-validation, 5
  blocks); without a donor
  (no other marker visible) ``f`` is the marker's mean position and only its own motion speaks;
- ``e`` the model's error, a zero-mean Gauss-Markov process with the Matern-3/2 covariance
  ``k(tau) = s^2 (1 + sqrt(3) |tau| / l) exp(-sqrt(3) |tau| / l)`` (tau in frames): the
  stationary solution of the linear SDE ``d[e, e'] = [[0, 1], [-lambda^2, -2 lambda]] [e, e'] dt
  + [0, q] dW``, ``lambda = sqrt(3) / l`` (a 2-state linear-Gaussian state-space model; its
  Kalman/RTS smoother and the Gaussian conditioning below give the same posterior);
- ``v`` white measurement noise, variance ``r``.

The noise is estimated from the data: ``z = e + v`` is observed at the training frames (marker
and donors visible), and ``(r, s^2, l)`` are fitted to its empirical semivariogram

    gamma(h) = E[(z(t+h) - z(t))^2] / 2 = r + s^2 (1 - (1 + sqrt(3) h/l) exp(-sqrt(3) h/l))

at lags up to twice the gap, minimising the pair-count-weighted squared log misfit: on a grid
of ``l`` and of ``r / (r + s^2)`` the best scale ``r + s^2`` is closed-form, the best cell wins.
The in-sample error of the mean model is smaller than its error on frames it was not fitted
to; per axis, ``s^2`` and ``r`` are scaled by the ratio (>= 1) of the blocked cross-validated
to the in-sample mean squared error, with blocks of about the gap's length (3 to 5 blocks), so
that the interval is honest where the model has to extrapolate.

The posterior of ``e`` at the gap frames G given the observed ``e + v`` at the training frames O
within reach (``max(gap, 4 l)`` frames, at most ``MAX_SIDE_OBSERVATIONS`` each side: the
Matern-3/2 process is Markov in ``(e, e')``, the nearest samples carry what the far ones say),
by Cholesky (``scipy.linalg``):

    mean = K_GO (K_OO + r I)^-1 z_O,   var = s^2 + r - diag(K_GO (K_OO + r I)^-1 K_OG),

so the fill is ``f + mean`` (it meets the measured samples at both ends, as the end ramp of the
baselines does by hand) and its std ``sqrt(var)`` per axis (the std of the measured sample the
marker would have had). A sample whose std (``std_m``: per-axis RMS) is above
``max_fill_std_m`` stays missing (cause ``too_uncertain``, or ``out_of_volume`` where no marker
was visible); a marker never seen stays missing.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from engine.geometry import BoolArray, FloatArray
from engine.repair.baselines import (
    Clusters,
    Predictor,
    pca_predict_with,
    rigid_donors,
    rigid_predict,
)
from engine.repair.clusters import resolve_clusters
from engine.repair.gaps import (
    IntArray,
    Segment,
    donor_segments,
    find_gaps,
    training_frames,
    visible,
)
from engine.repair.result import RepairOptions, RepairResult, missing_causes

CV_BLOCKS = 5
MAX_SIDE_OBSERVATIONS = 400  # measured frames conditioned on, each side of a gap segment
SQRT3 = float(np.sqrt(3.0))
NUGGET_GRID = np.geomspace(1e-5, 0.5, 32)  # r / (r + s^2)


def matern32(tau: FloatArray, variance: float, length: float) -> FloatArray:
    """``k(tau) = s^2 (1 + sqrt(3)|tau|/l) exp(-sqrt(3)|tau|/l)``."""
    a = SQRT3 * np.abs(tau) / length
    out: FloatArray = variance * (1.0 + a) * np.exp(-a)
    return out


def semivariogram(z: FloatArray, lags: IntArray) -> tuple[FloatArray, FloatArray]:
    """Empirical ``gamma(h) = mean((z(t+h) - z(t))^2) / 2`` over the pairs with both values
    finite, and the pair counts, at each lag of ``lags``."""
    gamma = np.full(len(lags), np.nan)
    count = np.zeros(len(lags))
    for i, h in enumerate(lags):
        d = z[h:] - z[:-h]
        ok = np.isfinite(d)
        count[i] = ok.sum()
        if count[i]:
            gamma[i] = 0.5 * float(np.mean(d[ok] ** 2))
    return gamma, count


def fit_noise(z: FloatArray, max_lag: int) -> tuple[float, float, float]:
    """``(r, s^2, l)`` of the module docstring fitted to the semivariogram of ``z (T,)`` (NaN:
    not observed) at lags 1..max_lag (geometric)."""
    lags = np.unique(np.round(np.geomspace(1, max(max_lag, 2), 16)).astype(int))
    gamma, count = semivariogram(z, lags)
    ok = (count >= 5) & (gamma > 0)
    if ok.sum() < 3:
        var = float(np.nanvar(z)) if np.isfinite(z).sum() > 1 else 1e-6
        return 1e-3 * var + 1e-12, max(var, 1e-12), float(max_lag)
    h, g, n = lags[ok].astype(float), gamma[ok], count[ok]
    # grid over (l, rho = r / (r + s^2)); the scale S = r + s^2 minimising the squared log
    # misfit sum_h n_h (log gamma_h - log S - log shape_h)^2 is closed-form for each cell
    w = n / n.sum()
    lengths = np.geomspace(0.5, 20.0 * max(max_lag, 2), 48)
    a = SQRT3 * h[None, :] / lengths[:, None]
    f = 1.0 - (1.0 + a) * np.exp(-a)  # (L, H)
    shape = NUGGET_GRID[None, :, None] + (1 - NUGGET_GRID)[None, :, None] * f[:, None, :]
    log_ratio = np.log(g)[None, None, :] - np.log(shape)
    log_scale = np.sum(w * log_ratio, axis=-1)
    misfit = np.sum(w * (log_ratio - log_scale[..., None]) ** 2, axis=-1)
    i, j = np.unravel_index(int(np.argmin(misfit)), misfit.shape)
    scale = float(np.exp(log_scale[i, j]))
    r, s2, length = scale * NUGGET_GRID[j], scale * (1 - NUGGET_GRID[j]), lengths[i]
    return float(r), float(s2), float(length)


def gp_posterior(
    z: FloatArray, observed: IntArray, frames: IntArray, r: float, s2: float, length: float
) -> tuple[FloatArray, FloatArray]:
    """Posterior mean and variance (incl. ``r``) of ``e + v`` at ``frames`` given ``z`` at
    ``observed`` (module docstring)."""
    t_o = observed.astype(float)
    K = matern32(t_o[:, None] - t_o[None, :], s2, length)
    K[np.diag_indices_from(K)] += r
    L = cholesky(K, lower=True, check_finite=False)
    A = solve_triangular(  # L^-1 K_OG
        L,
        matern32(t_o[:, None] - frames.astype(float)[None, :], s2, length),
        lower=True,
        check_finite=False,
    )
    mean = A.T @ solve_triangular(L, z[observed], lower=True, check_finite=False)
    var = s2 + r - np.einsum("og,og->g", A, A)
    return mean, np.maximum(var, r)


def _cv_blocks(train_frames: int, gap_frames: int) -> int:
    """Cross-validation blocks of about the gap's length: 3 to ``CV_BLOCKS``."""
    return int(np.clip(train_frames // max(gap_frames, 1), 3, CV_BLOCKS))


def _blocked_cv_mse(
    positions_m: FloatArray,
    marker: int,
    donors: IntArray,
    train: BoolArray,
    predictor: Predictor,
    gap_frames: int,
) -> tuple[FloatArray, FloatArray]:
    """Per axis ``(3,)``, the in-sample and the blocked cross-validated mean squared error of
    ``predictor`` over the training frames, with 3 to 5 blocks of about ``gap_frames``."""
    frames = np.flatnonzero(train)
    fitted = predictor(positions_m, marker, donors, train, frames)
    in_mse: FloatArray = np.mean((fitted - positions_m[frames, marker]) ** 2, axis=0)
    blocks = _cv_blocks(len(frames), gap_frames)
    if len(frames) < 4 * blocks:
        return in_mse, in_mse
    errors = []
    for block in np.array_split(frames, blocks):
        held = train.copy()
        held[block] = False
        pred = predictor(positions_m, marker, donors, held, block)
        errors.append((pred - positions_m[block, marker]) ** 2)
    cv_mse: FloatArray = np.mean(np.concatenate(errors), axis=0)
    return in_mse, cv_mse


def _mean_model(
    positions_m: FloatArray,
    seen: BoolArray,
    marker: int,
    segment: Segment,
    clusters: Clusters,
    options: RepairOptions,
) -> tuple[str, Predictor | None, IntArray, BoolArray, FloatArray]:
    """The mean model of a segment: name, predictor (None: the marker's mean position), donors,
    training frames and the CV / in-sample error ratio (module docstring)."""
    if segment.donors.size == 0:
        return "dynamics", None, segment.donors, seen[:, marker].copy(), np.ones(3)
    candidates: list[tuple[str, Predictor, IntArray, BoolArray]] = []
    donors, train = training_frames(seen, marker, segment.donors)
    if donors.size and train.sum() >= 10:
        candidates.append(("pca", pca_predict_with(options.pca_sigma_m), donors, train))
    rigid_set = rigid_donors(clusters, options.rigid_donors)(positions_m, marker, segment.donors)
    if rigid_set.size >= 3:
        rigid_set, rigid_train = training_frames(seen, marker, rigid_set)
        if rigid_set.size >= 3 and rigid_train.sum() >= 10:
            candidates.append(("rigid", rigid_predict, rigid_set, rigid_train))
    if not candidates:
        return "dynamics", None, np.zeros(0, dtype=int), seen[:, marker].copy(), np.ones(3)
    length = segment.stop - segment.start
    scored = []
    for name, predictor, d, tr in candidates:
        in_mse, cv_mse = _blocked_cv_mse(positions_m, marker, d, tr, predictor, 1)
        scored.append((float(cv_mse.sum()), name, predictor, d, tr, in_mse, cv_mse))
    _, name, predictor, d, tr, in_mse, cv_mse = min(scored, key=lambda item: item[0])
    if _cv_blocks(int(tr.sum()), length) != CV_BLOCKS:
        in_mse, cv_mse = _blocked_cv_mse(positions_m, marker, d, tr, predictor, length)
    ratio = np.maximum(cv_mse / np.maximum(in_mse, 1e-30), 1.0)
    return name, predictor, d, tr, ratio


def smoother(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Repair every gap with the posterior of the model of the module docstring."""
    positions = np.asarray(positions_m, dtype=float)
    frames_n, markers = positions.shape[:2]
    seen = visible(positions)
    clusters = resolve_clusters(positions, clusters) if find_gaps(seen, options.targets) else []
    out = positions.copy()
    std_axes = np.where(seen[..., None], 0.0, np.full(positions.shape, np.nan))
    filled = np.zeros(seen.shape, dtype=bool)
    uncertain = np.zeros(seen.shape, dtype=bool)
    models: list[set[str]] = [set() for _ in range(markers)]
    for gap in find_gaps(seen, options.targets):
        if options.max_gap_frames is not None and gap.stop - gap.start > options.max_gap_frames:
            continue
        m = gap.marker
        for segment in donor_segments(seen, gap):
            name, predictor, donors, train, ratio = _mean_model(
                positions, seen, m, segment, clusters, options
            )
            gap_frames = np.arange(segment.start, segment.stop)
            train_frames = np.flatnonzero(train)
            every = np.concatenate((train_frames, gap_frames))
            if predictor is None:
                level = np.nanmean(positions[train, m], axis=0)
                mean_all = np.broadcast_to(level, (len(every), 3))
            else:
                mean_all = predictor(positions, m, donors, train, every)
            z = np.full((frames_n, 3), np.nan)
            z[train_frames] = positions[train_frames, m] - mean_all[: len(train_frames)]
            length_gap = len(gap_frames)
            fill = mean_all[len(train_frames) :].copy()
            var = np.zeros((length_gap, 3))
            for k in range(3):
                r, s2, length = fit_noise(z[:, k], max(2 * length_gap, 10))
                r, s2 = r * ratio[k], s2 * ratio[k]
                reach = max(length_gap, int(4 * length), 10)
                before = train_frames[
                    (train_frames >= segment.start - reach) & (train_frames < segment.start)
                ][-MAX_SIDE_OBSERVATIONS:]
                after = train_frames[
                    (train_frames >= segment.stop) & (train_frames < segment.stop + reach)
                ][:MAX_SIDE_OBSERVATIONS]
                near = np.concatenate((before, after))
                if near.size == 0:
                    var[:, k] = s2 + r
                    continue
                mu, v = gp_posterior(z[:, k], near, gap_frames, r, s2, length)
                fill[:, k] += mu
                var[:, k] = v
            std = np.sqrt(var.mean(axis=1))
            ok = std <= options.max_fill_std_m
            out[gap_frames[ok], m] = fill[ok]
            std_axes[gap_frames[ok], m] = np.sqrt(var[ok])
            filled[gap_frames[ok], m] = True
            uncertain[gap_frames[~ok], m] = True
            if ok.any():
                models[m].add(name)
    std_m = np.sqrt(np.mean(std_axes**2, axis=-1))
    return RepairResult(
        method="smoother",
        positions_m=out,
        filled=filled,
        std_m=std_m,
        still_missing_by_cause=missing_causes(positions, out, uncertain),
        std_axes_m=std_axes,
        models=tuple("+".join(sorted(s)) for s in models),
    )
