"""Accuracy of a reconstruction: error series, per-marker statistics, posterior mass, occlusions."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.compiled import kernel
from engine.geometry import BoolArray, FloatArray, crossing_angle_rad
from engine.resampling import inverse_cdf


def radius_key(radius_mm: float) -> str:
    """Field suffix for a radius: 100.0 -> '100mm', 12.5 -> '12.5mm'."""
    return f"{radius_mm:g}mm"


def error_series_mm(estimates_m: FloatArray, truth_m: FloatArray) -> FloatArray:
    """Euclidean error ``(T, M)`` in mm; NaN where the truth is unknown."""
    return 1000.0 * np.linalg.norm(estimates_m - truth_m, axis=-1)


def marker_statistics(errors_mm: FloatArray, radii_mm: list[float]) -> list[dict[str, Any]]:
    """Per marker: ERM (mean), std, max, RMSE, and P(error <= r) as the fraction of frames.

    Frames without truth (NaN errors) are left out; a marker with no evaluated frame gets
    None rather than NaN.
    """
    rows = []
    for m in range(errors_mm.shape[1]):
        e = errors_mm[:, m]
        e = e[~np.isnan(e)]
        row: dict[str, Any] = {"marker": m + 1, "frames_evaluated": int(e.size)}
        if e.size:
            row |= {
                "mean_error_mm": float(e.mean()),
                "std_error_mm": float(e.std()),
                "max_error_mm": float(e.max()),
                "rmse_mm": float(np.sqrt(np.mean(e * e))),
            }
            row |= {f"p_within_{radius_key(r)}": float(np.mean(e <= r)) for r in radii_mm}
        else:
            row |= dict.fromkeys(["mean_error_mm", "std_error_mm", "max_error_mm", "rmse_mm"])
            row |= {f"p_within_{radius_key(r)}": None for r in radii_mm}
        rows.append(row)
    return rows


class PosteriorMass:
    """Observer accumulating the posterior probability within r of the truth, per frame.

    mass[r, k, m] = sum_i w_i 1(|x_i - x_true| <= r) for marker m's posterior at frame k;
    NaN where the truth is unknown.
    """

    def __init__(self, truth_m: FloatArray, radii_mm: list[float]) -> None:
        self.truth_m = truth_m
        self.radii_m = np.asarray(radii_mm, dtype=float) / 1000.0
        self.mass = np.full((len(radii_mm), *truth_m.shape[:2]), np.nan)

    def __call__(self, frame: int, positions_m: FloatArray, weights: FloatArray) -> None:
        mass = np.empty((self.radii_m.size, positions_m.shape[1]))
        _mass_within(positions_m, weights, self.truth_m[frame], self.radii_m**2, mass)
        known = ~np.isnan(self.truth_m[frame, :, 0])
        self.mass[:, frame] = np.where(known, mass, np.nan)

    def marker_means(self) -> FloatArray:
        """Mass averaged over the frames with truth: ``(R, M)`` (NaN for a marker with none)."""
        counts = np.sum(~np.isnan(self.mass), axis=1)
        totals = np.nansum(self.mass, axis=1)
        return np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)


class CloudSampler:
    """Observer keeping a bounded sample of the particle cloud at every ``every``-th frame.

    The sample is deterministic given the weights (systematic selection with a fixed offset),
    so it draws nothing from the filter's random stream. ``cloud_m`` is ``(F, S, M, 2)``.
    """

    def __init__(self, frames: int, every: int, particles: int, max_frames: int = 100) -> None:
        chosen = np.arange(0, frames, every)
        if chosen.size > max_frames:
            chosen = np.unique(np.linspace(0, frames - 1, max_frames).round().astype(int))
        self.frames = chosen
        self.particles = particles
        self._slot = {int(k): i for i, k in enumerate(chosen)}
        self.cloud_m: FloatArray | None = None

    def __call__(self, frame: int, positions_m: FloatArray, weights: FloatArray) -> None:
        slot = self._slot.get(frame)
        if slot is None or self.particles == 0:
            return
        m = positions_m.shape[1]
        if self.cloud_m is None:
            self.cloud_m = np.full((self.frames.size, self.particles, m, 2), np.nan)
        u = np.broadcast_to(
            ((np.arange(self.particles) + 0.5) / self.particles)[:, None], (self.particles, m)
        )
        index = inverse_cdf(weights, u)
        self.cloud_m[slot] = positions_m[index, np.arange(m)]


def cameras_not_seeing(visible: BoolArray) -> FloatArray:
    """The occlusion chronogram ``(T, M)``: how many cameras do not see each marker."""
    return visible.shape[-1] - visible.sum(axis=-1)


def hypothesis_violations(
    visible: BoolArray, evaluated: BoolArray, min_cameras: int = 2
) -> list[int]:
    """The thesis' count check ("every marker seen by >= 2 cameras"): frames in which some
    evaluated marker is seen by fewer than ``min_cameras`` cameras. It counts cameras, not
    geometry: ``observable_markers`` is the check that the cameras can place the marker."""
    broken = (visible.sum(axis=-1) < min_cameras) & evaluated
    return [int(k) for k in np.flatnonzero(broken.any(axis=1))]


def observable_markers(
    points_m: FloatArray,
    cameras_m: FloatArray,
    visible: BoolArray,
    min_crossing_angle_deg: float,
) -> BoolArray:
    """The geometric 2-camera check, ``(T, M)``: marker m is observable at frame k when two
    cameras that see it have lines of sight to it (from ``points_m``, ``(T, M, 2)``) crossing
    at ``min_crossing_angle_deg`` or more. Co-located cameras, or cameras on one line with the
    marker, see it but cannot place it along that line: not observable. NaN points: not
    observable. Loops over the C cameras, vectorised over frames, markers and partners."""
    min_angle_rad = np.deg2rad(min_crossing_angle_deg)
    observable = np.zeros(visible.shape[:2], dtype=bool)
    pairs_from = points_m[..., None, :]  # (T, M, 1, 2) against (C - a - 1, 2) partners
    for a in range(cameras_m.shape[0] - 1):
        angle = crossing_angle_rad(pairs_from, cameras_m[a], cameras_m[a + 1 :])
        seen_by_both = visible[..., a, None] & visible[..., a + 1 :]
        observable |= np.any(seen_by_both & (angle >= min_angle_rad), axis=-1)
    return observable


def observability_violations(observable: BoolArray, evaluated: BoolArray) -> list[int]:
    """Frames in which some evaluated marker is not observable (``observable_markers``)."""
    return [int(k) for k in np.flatnonzero((~observable & evaluated).any(axis=1))]


@kernel
def _mass_within(
    positions_m: FloatArray,
    weights: FloatArray,
    truth_m: FloatArray,
    radii_squared_m2: FloatArray,
    out: FloatArray,
) -> None:
    """out[r, m] = sum_i w_i 1(|x_i,m - truth_m|^2 <= radius_r^2), one pass over ``(N, M)``."""
    n, markers = weights.shape
    out[:] = 0.0
    for i in range(n):
        for m in range(markers):
            dx = positions_m[i, m, 0] - truth_m[m, 0]
            dy = positions_m[i, m, 1] - truth_m[m, 1]
            squared = dx * dx + dy * dy
            for r in range(radii_squared_m2.size):
                out[r, m] += weights[i, m] * (squared <= radii_squared_m2[r])
