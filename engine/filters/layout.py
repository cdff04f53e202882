"""Rigid-body geometry from triangulated markers: the pose that fits a layout, and a layout
learnt online.

``fit_pose``: the least-squares rotation and translation placing body-frame offsets o_m onto
points p_m (2D orthogonal Procrustes / Kabsch: theta = atan2(sum o' x p', sum o' . p') on the
centred sets, c = mean p - R(theta) mean o).

``OnlineLayout``: the body-frame offsets as a shared Gaussian per marker, updated every frame a
marker is triangulated (seen by >= 2 cameras): the point mapped into the body frame by the
filter's posterior pose, b = R(theta)^T (p - c), is a noisy measurement of the offset, and the
estimate is their running mean with its standard error (sample spread / sqrt(n)); a
stochastic-approximation EM step per frame (the E-step the filter's pose posterior, the M-step
the offsets given it; cf. Cappe 2011, "Online EM algorithm for hidden Markov models", JCGS 20).
The prior layout counts as ``prior_weight`` samples per marker (the rigid filter: 10 for the
markers measured at frame 0, 0 for the others, whose prior offset came from a later frame), and
the rigid filter runs a pilot pass first (two EM iterations: the main pass starts from the
pilot's layout). A marker never triangulated keeps its prior offset; one first seen late gets
its offset from then on. The reported standard error treats the frames' samples as
independent (pose errors are correlated in time: a lower bound on the offset's error).
"""

from __future__ import annotations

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


class OnlineLayout:
    """Running estimate of ``(M, 2)`` body-frame offsets with per-marker sample counts."""

    def __init__(self, prior_offsets_m: FloatArray, prior_weight: FloatArray) -> None:
        self.offsets_m = prior_offsets_m.copy()
        markers = prior_offsets_m.shape[0]
        self.count = np.zeros(markers)
        self.sum = np.zeros((markers, 2))
        self.sum_sq = np.zeros((markers, 2))
        self.prior_m = prior_offsets_m.copy()
        self.prior_weight = prior_weight

    def update(self, points_m: FloatArray, centre_m: FloatArray, theta_rad: float) -> BoolArray:
        """Add the triangulated points ``(M, 2)`` (NaN = not triangulated) seen from the pose
        (centre, theta); return which markers' offsets changed."""
        seen = ~np.isnan(points_m[:, 0])
        if not seen.any():
            return seen
        c, s = np.cos(theta_rad), np.sin(theta_rad)
        d = points_m[seen] - centre_m
        body = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)
        self.count[seen] += 1
        self.sum[seen] += body
        self.sum_sq[seen] += body**2
        w = self.prior_weight[seen, None]
        self.offsets_m[seen] = (w * self.prior_m[seen] + self.sum[seen]) / (
            w + self.count[seen, None]
        )
        return seen

    def std_m(self) -> FloatArray:
        """Standard error ``(M, 2)`` of each offset (NaN before two samples)."""
        n = self.count[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            var = (self.sum_sq - self.sum**2 / n) / (n - 1)
            se: FloatArray = np.where(n >= 2, np.sqrt(np.maximum(var, 0.0) / n), np.nan)
        return se
