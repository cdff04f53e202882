"""Does the filter still explain its measurements? A per-frame consistency test.

Before frame k's update, a filter predicts where each marker is: mean mu and covariance P of
its predicted cloud (or Kalman prediction). Linearising the bearing of marker m from camera c,
z = atan2(dy, dx) with (dx, dy) = mu - camera_c and r^2 = dx^2 + dy^2, H = (-dy, dx) / r^2, the
predicted bearings of the cameras that measured it are Gaussian with covariance
S_m = H_m P_m H_m^T + diag(sigma_c^2), and the normalised innovation squared (NIS)
nu_m^T S_m^{-1} nu_m, nu_m = wrap(z_m - h(mu_m)), is chi-square with as many degrees of freedom
as bearings (Bar-Shalom, Li & Kirubarajan 2001, "Estimation with Applications to Tracking and
Navigation", sec. 5.4: the filter consistency test). Markers are summed as independent (exact
for per-marker filters; for a rigid body the pose correlates them and the sum is conservative
in neither direction, a screening statistic). A frame is ``inconsistent`` when the chi-square
tail probability of its NIS is below ``CONSISTENCY_ALPHA``: under the filter's own model that
happens in a fraction ALPHA of frames; a filter that lost the target (motion faster than its
model, a wrong layout) fails it frame after frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from engine.geometry import BoolArray, FloatArray, wrap_angle

CONSISTENCY_ALPHA = 1e-3
"""Nominal false-alarm rate of the per-frame test."""
LOST_AFTER_FRAMES = 3
"""The rigid filter re-initialises after this many consecutive inconsistent frames."""


def bearing_nis(
    mean_m: FloatArray,
    covariance_m2: FloatArray,
    bearings_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
) -> tuple[float, int]:
    """NIS of one frame's bearings ``(M, C)`` (NaN = not measured) against predicted marker
    means ``(M, 2)`` and covariances ``(M, 2, 2)``: (sum over markers, degrees of freedom)."""
    d = mean_m[:, None, :] - cameras_m[None, :, :]  # (M, C, 2)
    r2 = np.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, 1e-12)
    h = np.stack([-d[..., 1], d[..., 0]], axis=-1) / r2[..., None]  # (M, C, 2)
    innovation = wrap_angle(bearings_rad - np.arctan2(d[..., 1], d[..., 0]))
    observed = ~np.isnan(bearings_rad)
    # Unmeasured bearings: a zero row of H and a zero innovation, so S stays block-diagonal and
    # they add nothing; all markers' C x C systems are then solved at once.
    h = h * observed[..., None]
    nu = np.where(observed, innovation, 0.0)
    s = np.einsum("mci,mij,mdj->mcd", h, covariance_m2, h) + np.diag(noise_std_rad**2)
    total = float(np.sum(nu * np.linalg.solve(s, nu[..., None])[..., 0]))
    return total, int(observed.sum())


@lru_cache(maxsize=4096)
def nis_threshold(dof: int) -> float:
    """The NIS above which a frame with ``dof`` bearings is inconsistent: the chi-square
    quantile of 1 - CONSISTENCY_ALPHA (infinite when nothing was measured)."""
    return float(chi2.isf(CONSISTENCY_ALPHA, dof)) if dof > 0 else math.inf


def nis_tail_probability(nis: FloatArray, dof: FloatArray) -> FloatArray:
    """P(chi2_dof >= nis) per frame; 1 where nothing was measured (dof 0)."""
    p: FloatArray = np.where(dof > 0, chi2.sf(nis, np.maximum(dof, 1)), 1.0)
    return p


@dataclass(frozen=True)
class ConsistencyTrace:
    """Per frame: NIS ``(T,)``, its degrees of freedom ``(T,)``, tail probability ``(T,)``, the
    ``inconsistent`` flag ``(T,)``; and the frames where the filter re-initialised."""

    nis: FloatArray
    dof: FloatArray
    p_value: FloatArray
    inconsistent: BoolArray
    reinitialised_frames: list[int]

    @classmethod
    def from_nis(
        cls, nis: FloatArray, dof: FloatArray, reinitialised_frames: list[int] | None = None
    ) -> ConsistencyTrace:
        p = nis_tail_probability(nis, dof)
        return cls(nis, dof, p, p < CONSISTENCY_ALPHA, list(reinitialised_frames or []))

    def summary(self) -> dict[str, object]:
        """The result's summary fields."""
        frames = [int(k) for k in np.flatnonzero(self.inconsistent)]
        return {
            "inconsistent_frames": frames,
            "inconsistent_frame_count": len(frames),
            "consistency": {
                "statistic": "normalised innovation squared of the bearings (chi-square)",
                "alpha": CONSISTENCY_ALPHA,
                "inconsistent_fraction": len(frames) / max(1, self.inconsistent.size),
                "reinitialised_frames": self.reinitialised_frames,
            },
        }


def inconsistency_message(summary: dict[str, object]) -> str | None:
    """The CLI's line for a run whose filter failed the consistency test, else None."""
    count = summary.get("inconsistent_frame_count")
    if not isinstance(count, int) or count == 0:
        return None
    info = summary.get("consistency")
    reinit = info.get("reinitialised_frames", []) if isinstance(info, dict) else []
    line = f"filter inconsistent in {count} frames: motion faster than the model?"
    if reinit:
        line += f" (re-initialised from triangulation at frames {reinit})"
    return line


def posterior_predictive_consistency(
    estimates_m: FloatArray,
    covariances_m2: FloatArray,
    bearings_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
    prior_mean_m: FloatArray,
    prior_std_m: float,
    position_process_m2: FloatArray,
    constant_velocity: bool,
) -> ConsistencyTrace:
    """The test for a filter that reports only its posteriors ``(T, M, 2)``, ``(T, M, 2, 2)``:
    frame k's prediction is rebuilt from frame k - 1's posterior under the motion model's
    position part, mu = x_{k-1} (random walk; exact for the per-marker random-walk filters) or
    x_{k-1} + (x_{k-1} - x_{k-2}) (constant velocity, the velocity by differencing, its
    variance P_{k-1} + P_{k-2} added), P = P_{k-1} + Q_pos; frame 0's is the prior."""
    frames, markers = estimates_m.shape[:2]
    nis, dof = np.zeros(frames), np.zeros(frames)
    prior_cov = np.broadcast_to(prior_std_m**2 * np.eye(2), (markers, 2, 2))
    for k in range(frames):
        if k == 0:
            mean, cov = prior_mean_m, prior_cov
        else:
            mean, cov = estimates_m[k - 1], covariances_m2[k - 1] + position_process_m2
            if constant_velocity and k >= 2:
                mean = mean + (estimates_m[k - 1] - estimates_m[k - 2])
                cov = cov + covariances_m2[k - 1] + covariances_m2[k - 2]
        nis[k], dof[k] = bearing_nis(mean, cov, bearings_rad[k], cameras_m, noise_std_rad)
    return ConsistencyTrace.from_nis(nis, dof)
