"""Accuracy of a reconstruction: error series, per-marker statistics, posterior mass, occlusions."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.compiled import kernel
from engine.geometry import BoolArray, FloatArray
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

    mass[r, k, m] = sum_i w_i 1(|x_i - x_true| <= r) for marker m's posterior at frame k,
    clipped to [0, 1] (a sum of normalised weights can round to 1.0000000000000004); NaN where
    the truth is unknown.
    """

    def __init__(self, truth_m: FloatArray, radii_mm: list[float]) -> None:
        self.truth_m = truth_m
        self.radii_m = np.asarray(radii_mm, dtype=float) / 1000.0
        self.mass = np.full((len(radii_mm), *truth_m.shape[:2]), np.nan)

    def __call__(self, frame: int, positions_m: FloatArray, weights: FloatArray) -> None:
        mass = np.empty((self.radii_m.size, positions_m.shape[1]))
        _mass_within(positions_m, weights, self.truth_m[frame], self.radii_m**2, mass)
        np.clip(mass, 0.0, 1.0, out=mass)  # a probability, whatever the rounding of the sum
        known = ~np.isnan(self.truth_m[frame, :, 0])
        self.mass[:, frame] = np.where(known, mass, np.nan)

    def marker_means(self) -> FloatArray:
        """Mass averaged over the frames with truth: ``(R, M)`` (NaN for a marker with none)."""
        counts = np.sum(~np.isnan(self.mass), axis=1)
        totals = np.nansum(self.mass, axis=1)
        means = np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)
        return np.clip(means, 0.0, 1.0)


class CloudSampler:
    """Observer keeping a bounded sample of the particle cloud at every ``every``-th frame.

    The sample is deterministic given the weights (systematic selection with a fixed offset),
    so it draws nothing from the filter's random stream. ``cloud_m`` is ``(F, S, M, D)``.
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
        m, d = positions_m.shape[1:]
        if self.cloud_m is None:
            self.cloud_m = np.full((self.frames.size, self.particles, m, d), np.nan)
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


OBSERVABILITY_CHUNK_ELEMENTS = 1 << 18
"""Frames are checked in chunks of at most this many (frame, marker, camera) elements, so the
check's temporaries stay a few MB whatever the run's size."""
_NO_LINE = 7.0
"""Stands for 'no line of sight' among line directions in [0, pi)."""
_ROW_SPAN = 8.0
"""Rows (frame, marker) of a chunk are laid end to end ``_ROW_SPAN`` apart for one sort."""


def observable_markers(
    points_m: FloatArray,
    cameras_m: FloatArray,
    visible: BoolArray,
    min_crossing_angle_deg: float,
    chunk_elements: int = OBSERVABILITY_CHUNK_ELEMENTS,
) -> BoolArray:
    """The geometric 2-camera check, ``(T, M)``: marker m is observable at frame k when two
    cameras that see it have lines of sight to it (from ``points_m``, ``(T, M, 2)``) crossing
    at ``min_crossing_angle_deg`` or more (``engine.geometry.crossing_angle_rad``). Co-located
    cameras, or cameras on one line with the marker, see it but cannot place it along that
    line: not observable. NaN points, and points on a camera: no line of sight.

    Without a loop over camera pairs: with each seeing camera's line direction psi in
    [0, pi), two lines cross at min(d, pi - d), d = |psi_a - psi_b|; so a pair reaches the
    angle theta iff, in sorted order, the first psi_b >= psi_a + theta lies within
    psi_a + pi - theta. O(T M C log C) time, chunked over frames.
    """
    theta_rad = float(np.deg2rad(min_crossing_angle_deg))
    frames, markers, cameras = visible.shape
    observable = np.zeros((frames, markers), dtype=bool)
    step = max(1, chunk_elements // max(1, markers * cameras))
    for start in range(0, frames, step):
        chunk = slice(start, start + step)
        observable[chunk] = _observable_chunk(points_m[chunk], cameras_m, visible[chunk], theta_rad)
    return observable


def _observable_chunk(
    points_m: FloatArray, cameras_m: FloatArray, visible: BoolArray, theta_rad: float
) -> BoolArray:
    delta = points_m[..., None, :] - cameras_m  # (t, M, C, 2): camera -> point
    direction = np.mod(np.arctan2(delta[..., 1], delta[..., 0]), np.pi)  # the line, in [0, pi)
    has_line = visible & ~np.isnan(direction) & ~(delta == 0.0).all(axis=-1)
    psi = np.sort(np.where(has_line, direction, _NO_LINE), axis=-1)
    offsets = (_ROW_SPAN * np.arange(psi.shape[0] * psi.shape[1])).reshape(psi.shape[:2])
    laid = (psi + offsets[..., None]).reshape(-1)  # sorted: rows are _ROW_SPAN apart
    first = np.searchsorted(laid, (psi + theta_rad + offsets[..., None]).reshape(-1))
    found = (first < laid.size).reshape(psi.shape)
    partner = laid[np.minimum(first, laid.size - 1)].reshape(psi.shape) - offsets[..., None]
    # A partner from the next row sits >= _ROW_SPAN above; 'no line' is _NO_LINE.
    crossing = (
        found & (psi < _NO_LINE) & (partner < _NO_LINE) & (partner - psi <= np.pi - theta_rad)
    )
    return np.asarray(crossing.any(axis=-1))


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
    """out[r, m] = sum_i w_i 1(|x_i,m - truth_m|^2 <= radius_r^2), one pass over ``(N, M)``
    (every one of the D coordinates: x, y in a planar scene, x, y, z in a 3D one)."""
    n, markers = weights.shape
    dimension = positions_m.shape[2]
    out[:] = 0.0
    for i in range(n):
        for m in range(markers):
            dx = positions_m[i, m, 0] - truth_m[m, 0]
            dy = positions_m[i, m, 1] - truth_m[m, 1]
            squared = dx * dx + dy * dy  # planar: the sum it always was, bit for bit
            for j in range(2, dimension):
                dz = positions_m[i, m, j] - truth_m[m, j]
                squared += dz * dz
            for r in range(radii_squared_m2.size):
                out[r, m] += weights[i, m] * (squared <= radii_squared_m2[r])
