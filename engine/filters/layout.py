"""Rigid-body geometry from triangulated markers: the pose that fits a layout, and the layout
learnt from every frame.

``fit_pose``: the least-squares rotation and translation placing body-frame offsets o_m onto
points p_m (2D orthogonal Procrustes / Kabsch: theta = atan2(sum o' x p', sum o' . p') on the
centred sets, c = mean p - R(theta) mean o); ``fit_poses`` the same for every frame at once.

``procrustes_layout``: the body-frame offsets from all frames' triangulated markers (seen by >= 2
cameras) by generalised Procrustes analysis (Gower 1975): alternately fit every frame's pose to
the current layout and average each marker's points mapped into the body frame,
b = R(theta)^T (p - c). A batch estimate over the whole recording at O(T M) per iteration (no
particles): triangulated markers are noisy (pi/180 at 10 m: ~0.1 m per marker, against a body
of 0.15-0.6 m), so the frame-0 layout is off by 80-180 mm RMS and only many frames average that
out; a marker first seen late gets its offset from the frames that saw it. ``LayoutEstimate``
holds the result with its per-marker standard error (sample spread / sqrt(n), frames taken as
independent: a lower bound on the offset's error). For an SE(3) body the same formulas hold with
3-vectors and the 3D Kabsch rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.geometry import BoolArray, FloatArray


def fit_pose(offsets_m: FloatArray, points_m: FloatArray) -> tuple[FloatArray, float, float]:
    """(centre ``(2,)``, theta_rad, rms residual m) placing offsets ``(K, 2)`` on points
    ``(K, 2)``, K >= 2."""
    o_mean, p_mean = offsets_m.mean(axis=0), points_m.mean(axis=0)
    o, p = offsets_m - o_mean, points_m - p_mean
    theta = float(np.arctan2(np.sum(o[:, 0] * p[:, 1] - o[:, 1] * p[:, 0]), np.sum(o * p)))
    rotation = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    centre = p_mean - rotation @ o_mean
    residual = points_m - (centre + offsets_m @ rotation.T)
    return centre, theta, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


@dataclass(frozen=True)
class LayoutEstimate:
    """Body-frame offsets ``(M, 2)``, the frames each was estimated from ``(M,)`` and the
    offsets' standard errors ``(M, 2)`` (NaN before two samples or for a given layout)."""

    offsets_m: FloatArray
    count: FloatArray
    std_m: FloatArray


def fit_poses(offsets_m: FloatArray, points_m: FloatArray, weights: FloatArray) -> FloatArray:
    """``fit_pose`` per frame, weighted: offsets ``(M, 2)`` on points ``(T, M, 2)`` with weights
    ``(T, M)`` (0 = not used): poses ``(T, 3)`` (c_x, c_y, theta), NaN for frames with fewer
    than 2 markers used. theta = atan2(sum w o' x p', sum w o' . p') about the weighted
    centroids."""
    used = weights > 0
    w = np.where(used, weights, 0.0)[..., None]  # (T, M, 1)
    total = w.sum(axis=1)  # (T, 1)
    p = np.where(used[..., None], points_m, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        o_mean = (w * offsets_m).sum(axis=1) / total  # (T, 2)
        p_mean = (w * p).sum(axis=1) / total
    o = (offsets_m - o_mean[:, None]) * w
    q = (p - p_mean[:, None]) * used[..., None]
    cross = np.sum(o[..., 0] * q[..., 1] - o[..., 1] * q[..., 0], axis=1)
    dot = np.sum(o * q, axis=(1, 2))
    theta = np.arctan2(cross, dot)
    c, s = np.cos(theta), np.sin(theta)
    centre = p_mean - np.stack(
        [c * o_mean[:, 0] - s * o_mean[:, 1], s * o_mean[:, 0] + c * o_mean[:, 1]], axis=-1
    )
    poses: FloatArray = np.concatenate([centre, theta[:, None]], axis=1)
    poses[used.sum(axis=1) < 2] = np.nan
    return poses


PROCRUSTES_ITERATIONS = 8
"""Alternations of ``procrustes_layout`` (it has converged to well under a millimetre)."""


def procrustes_layout(
    points_m: FloatArray,
    covariances_m2: FloatArray,
    valid: BoolArray,
    initial_m: FloatArray,
    anchors: BoolArray,
) -> tuple[LayoutEstimate, FloatArray]:
    """The layout from every frame's position fixes (triangulated markers) ``(T, M, 2)`` with
    covariances ``(T, M, 2, 2)`` where ``valid`` ``(T, M)``, by generalised Procrustes analysis
    (Gower 1975, Psychometrika 40: 33-51) with the fixes' precisions: alternate
    (1) each frame's pose (c_k, theta_k) fitted to the current layout (``fit_poses``, weights
    1 / tr P_km), and (2) each marker's offset as the precision-weighted mean of its fixes
    mapped into the body frame, o_m = (sum_k R_k^T J_km R_k)^-1 sum_k R_k^T J_km (p_km - c_k),
    J = P^-1: the maximum-likelihood offset given the poses. The first fits use only the
    ``anchors`` ``(M,)`` (the markers whose ``initial_m`` offsets are trusted: those fixed at
    frame 0), whose body frame the result keeps (each iteration's layout is moved back onto
    it). Returns the layout (offsets; frames per marker; standard errors sqrt(diag((sum_k
    R^T J R)^-1)), frames as independent and poses as exact: a lower bound) and the poses
    ``(T, 3)`` of the last fits (NaN where a frame had fewer than 2 fixes). A marker never
    fixed keeps its initial offset."""
    frames, markers, _ = points_m.shape
    eye = np.eye(2)
    safe = np.where(valid[..., None, None], covariances_m2, eye)
    information = np.where(valid[..., None, None], np.linalg.inv(safe), 0.0)
    weights = np.where(valid, 1.0 / np.trace(safe, axis1=-2, axis2=-1), 0.0)
    offsets = initial_m.copy()
    poses = np.full((frames, 3), np.nan)
    total = np.zeros((markers, 2, 2))
    counts = np.zeros(markers)
    use = weights * anchors
    for _ in range(PROCRUSTES_ITERATIONS):
        poses = fit_poses(offsets, points_m, use)
        posed = np.asarray(valid & ~np.isnan(poses[:, :1]))
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        rotation = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (T, 2, 2)
        any_posed = np.asarray(np.any(posed, axis=1))
        rotation = np.where(any_posed[:, None, None], rotation, eye)
        j = np.where(posed[..., None, None], information, 0.0)
        d = np.where(posed[..., None], points_m - np.nan_to_num(poses[:, None, :2]), 0.0)
        total = np.einsum("tji,tmjk,tkl->mil", rotation, j, rotation)
        rhs = np.einsum("tji,tmjk,tmk->mi", rotation, j, d)
        counts = posed.sum(axis=0).astype(float)
        learnt = np.asarray(counts > 0)
        solved = np.linalg.solve(np.where(learnt[:, None, None], total, eye), rhs[..., None])
        new = np.where(learnt[:, None], solved[..., 0], offsets)
        fit = anchors & learnt
        if fit.sum() >= 2:  # keep the anchors' body frame (the layout's gauge)
            centre, theta, _ = fit_pose(new[fit], initial_m[fit])
            cos, sin = np.cos(theta), np.sin(theta)
            new = centre + new @ np.array([[cos, sin], [-sin, cos]])
        offsets = new
        use = weights
    learnt = np.asarray(counts > 0)
    covariance = np.linalg.inv(np.where(learnt[:, None, None], total, eye))
    std = np.where(
        (counts >= 2)[:, None], np.sqrt(np.diagonal(covariance, axis1=-2, axis2=-1)), np.nan
    )
    return LayoutEstimate(offsets, counts, std), poses
