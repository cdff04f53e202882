"""Does the filter still explain its measurements? A per-frame consistency test.

Before frame k's update, a filter predicts where each marker is: mean mu and covariance P of
its predicted cloud (or Kalman prediction). Linearising the sensor's measurement model h at mu
(``engine.sensors``: H = ``jacobian``, for a bearing z = atan2(dy, dx), H = (-dy, dx) / r^2), the
predicted measurements of the cameras that measured it are Gaussian with covariance
S_m = H_m P_m H_m^T + diag(sigma_c^2), and the normalised innovation squared (NIS)
nu_m^T S_m^{-1} nu_m, nu_m = ``residual``(z_m, h(mu_m)) (wrapped for bearings), is chi-square
with as many degrees of freedom as measured components (Bar-Shalom, Li & Kirubarajan 2001,
"Estimation with Applications to Tracking and Navigation", sec. 5.4: the filter consistency
test). Markers are summed as independent (exact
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

from engine.geometry import BoolArray, FloatArray
from engine.sensors import BearingCamera, Sensor

CONSISTENCY_ALPHA = 1e-3
"""Nominal false-alarm rate of the per-frame test."""
LOST_AFTER_FRAMES = 3
"""The rigid filter re-initialises after this many consecutive inconsistent frames."""


def sensor_nis(
    mean_m: FloatArray, covariance_m2: FloatArray, measured: FloatArray, sensor: Sensor
) -> tuple[float, int]:
    """NIS of one frame's measurements ``(M, C, *Z)`` (NaN = not measured) of ``sensor`` against
    predicted marker means ``(M, D)`` and covariances ``(M, D, D)``: (sum over markers, degrees
    of freedom = measured components). nu = ``sensor.residual``, H = ``sensor.jacobian``, R the
    sensor's noise: S = H P H^T + R per marker, its rows the cameras' components stacked."""
    markers = mean_m.shape[0]
    size = math.prod(sensor.measurement_shape)
    observed = ~np.isnan(measured.reshape(markers, -1))  # (M, C prod(Z))
    h = sensor.jacobian(mean_m).reshape(markers, observed.shape[1], -1)  # (M, R, D)
    innovation = sensor.residual(measured, sensor.project(mean_m)).reshape(markers, -1)
    noise_std = np.repeat(sensor.noise_std, size) if size > 1 else sensor.noise_std
    # Unmeasured rows, and rows h cannot predict at the mean (on a bearing camera, behind a
    # pinhole one: NaN Jacobian or prediction): a zero row of H and a zero innovation, so S
    # stays block-diagonal and they add nothing; all markers' R x R systems are solved at once.
    used = observed & np.isfinite(h).all(axis=-1) & np.isfinite(innovation)
    h = np.where(used[..., None], h, 0.0)
    nu = np.where(used, innovation, 0.0)
    s = np.einsum("mci,mij,mdj->mcd", h, covariance_m2, h) + np.diag(noise_std**2)
    total = float(np.sum(nu * np.linalg.solve(s, nu[..., None])[..., 0]))
    return total, int(used.sum())


def bearing_nis(
    mean_m: FloatArray,
    covariance_m2: FloatArray,
    bearings_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
) -> tuple[float, int]:
    """``sensor_nis`` of bearing cameras at ``cameras_m`` ``(C, 2)`` (bearings ``(M, C)``)."""
    sensor = BearingCamera(positions_m=cameras_m, noise_std_rad=noise_std_rad)
    return sensor_nis(mean_m, covariance_m2, bearings_rad, sensor)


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

    def summary(self, measured: str = "bearings") -> dict[str, object]:
        """The result's summary fields; ``measured``: what the cameras measure (``Sensor.
        measurement_name`` without its unit: 'bearings', 'centroids')."""
        frames = [int(k) for k in np.flatnonzero(self.inconsistent)]
        return {
            "inconsistent_frames": frames,
            "inconsistent_frame_count": len(frames),
            "consistency": {
                "statistic": f"normalised innovation squared of the {measured} (chi-square)",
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
    rigid = summary.get("rigid")
    note = rigid.get("note") if isinstance(rigid, dict) else None
    why = note if isinstance(note, str) and note else "motion faster than the model?"
    line = f"filter inconsistent in {count} frames: {why}"
    if reinit:
        line += f" (re-initialised from triangulation at frames {reinit})"
    return line


def posterior_predictive_consistency(
    estimates_m: FloatArray,
    covariances_m2: FloatArray,
    measured: FloatArray,
    sensor: Sensor,
    prior_mean_m: FloatArray,
    prior_std_m: float,
    position_process_m2: FloatArray,
    has_velocity: bool,
) -> ConsistencyTrace:
    """The test for a filter that reports only its posteriors ``(T, M, D)``, ``(T, M, D, D)``
    of the measurements ``(T, M, C, *Z)`` of ``sensor``:
    frame k's prediction is rebuilt from frame k - 1's posterior under the motion model's
    position part, mu = x_{k-1} (random walk; exact for the per-marker random-walk filters) or
    x_{k-1} + (x_{k-1} - x_{k-2}) (a model with a velocity, ``has_velocity``: constant velocity,
    the velocity by differencing, its
    variance P_{k-1} + P_{k-2} added), P = P_{k-1} + Q_pos; frame 0's is the prior."""
    frames, markers, d = estimates_m.shape
    nis, dof = np.zeros(frames), np.zeros(frames)
    prior_cov = np.broadcast_to(prior_std_m**2 * np.eye(d), (markers, d, d))
    for k in range(frames):
        if k == 0:
            mean, cov = prior_mean_m, prior_cov
        else:
            mean, cov = estimates_m[k - 1], covariances_m2[k - 1] + position_process_m2
            if has_velocity and k >= 2:
                mean = mean + (estimates_m[k - 1] - estimates_m[k - 2])
                cov = cov + covariances_m2[k - 1] + covariances_m2[k - 2]
        nis[k], dof[k] = sensor_nis(mean, cov, measured[k], sensor)
    return ConsistencyTrace.from_nis(nis, dof)
