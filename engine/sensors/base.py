"""The measurement-model interface every sensor kind implements.

A sensor is a frozen record of C cameras of one kind. It maps marker positions ``(..., M, D)``
(D = the scene's dimension, the sensor's ``dimension``) to measurements ``(..., M, C, *Z)``,
``Z = measurement_shape`` (``()`` for a bearing, ``(2,)`` for a pixel centroid), and gives what
the filters, the bound and the simulation need of it:

- ``project(points)``: h(x), the noise-free measurement, ``(..., M, C, *Z)`` (NaN where
  undefined: a point on the camera);
- ``jacobian(points)``: dh/dx at the points, ``(..., M, C, *Z, D)`` (non-finite where undefined);
- ``singular(points)``: ``(..., M, C)`` where h cannot be linearised (the filters drop that
  camera from the update and flag the marker degenerate);
- ``visible(points)``: ``(..., M, C)`` where the camera sees the point as its own geometry
  allows (defined, in the field of view, in range); occluders are ``engine.geometry.occluded``;
- ``residual(measured, predicted)``: z - h(x) in the measurement space (wrapped for angles);
- ``sample_mean(Z, weights)``: the weighted mean of measurements ``(M, S, C, *Z)`` over the
  sample axis S (sigma points), ``(M, C, *Z)``;
- ``log_likelihood(positions, measured)``: log p(z | x) up to a constant per marker for positions
  ``(N, M, D)`` and one frame's measurements ``(M, C, *Z)`` (NaN = not seen): ``(N, M)``;
- ``triangulate(measured)``: measurements ``(T, M, C, *Z)`` (NaN = not seen) -> positions
  ``(T, M, D)`` per frame and marker (no motion model), NaN where fewer than 2 usable cameras;
- ``position_fixes(measured)``: ``PositionFixes``, per-frame position fixes with covariances
  (the linear pseudo-measurements the ``kf`` filter updates with); any sensor can give
  ``PositionFixes.of_triangulation(self, measured)``: its ``triangulate`` points with the
  inverse Fisher information of the cameras that saw the marker (``information_covariance``);
- ``from_specs(cameras, default_noise)`` (classmethod): the sensor of a scene spec's cameras of
  its kind (``default_noise``: the scene's noise level for cameras that give none);
- ``measurement_name``: the key the measurements are stored, served and uploaded under
  (``bearings_rad``, ``centroids_px``);
- ``positions_m``: ``(C, D)`` the cameras' centres;
- ``noise_std``: ``(C,)`` the noise std of each camera's measurement components (Gaussian,
  independent components).

The registry ``engine.sensors.SENSORS`` names the kinds; a filter asks the problem for its
sensor (``TrackingProblem.sensor``) and never calls a camera model directly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from engine.geometry import BoolArray, FloatArray

CAMERA_CLEARANCE_M = 1e-9
"""A camera closer than this to the point a measurement is linearised at has no usable
measurement (its Jacobian is unbounded there)."""


class Sensor(Protocol):
    """C cameras of one kind: the measurement model of the tracking problem (module docstring)."""

    kind: ClassVar[str]
    measurement_shape: ClassVar[tuple[int, ...]]
    measurement_name: ClassVar[str]

    @classmethod
    def from_specs(cls, cameras: Sequence[Any], default_noise: float | None) -> Sensor:
        """The sensor of a scene spec's cameras (all of this kind)."""
        ...

    @property
    def positions_m(self) -> FloatArray:
        """``(C, D)`` the cameras' centres (the sight lines occlusion is tested on)."""
        ...

    @property
    def dimension(self) -> int:
        """D, the dimension of the points it measures."""
        ...

    @property
    def cameras(self) -> int:
        """C."""
        ...

    @property
    def noise_std(self) -> FloatArray:
        """``(C,)`` measurement noise std, in the measurement's unit."""
        ...

    def project(self, points_m: FloatArray) -> FloatArray: ...

    def jacobian(self, points_m: FloatArray) -> FloatArray: ...

    def singular(self, points_m: FloatArray) -> BoolArray: ...

    def visible(self, points_m: FloatArray) -> BoolArray: ...

    def residual(self, measured: FloatArray, predicted: FloatArray) -> FloatArray: ...

    def sample_mean(self, samples: FloatArray, weights: FloatArray) -> FloatArray: ...

    def log_likelihood(self, positions_m: FloatArray, measured: FloatArray) -> FloatArray: ...

    def triangulate(self, measured: FloatArray) -> FloatArray: ...

    def position_fixes(self, measured: FloatArray) -> PositionFixes: ...


@dataclass(frozen=True)
class PositionFixes:
    """Per-frame position fixes of every marker from its measurements alone: points
    ``(T, M, D)`` and covariances ``(T, M, D, D)`` where ``valid`` ``(T, M)`` (0 and the
    identity elsewhere), and ``degenerate`` ``(T, M)``: the marker was measured by two or more
    cameras but gives no fix, or a camera had to be left out."""

    points_m: FloatArray
    covariances_m2: FloatArray
    valid: BoolArray
    degenerate: BoolArray

    @classmethod
    def of_triangulation(cls, sensor: Sensor, measured: FloatArray) -> PositionFixes:
        """``sensor.triangulate`` points with ``information_covariance``; valid where both
        are finite, degenerate where two or more cameras measured the marker but not."""
        points = sensor.triangulate(measured)
        cov = information_covariance(sensor, measured, points)
        valid = np.asarray(np.isfinite(points).all(axis=-1) & np.isfinite(cov).all(axis=(-2, -1)))
        frames, markers = valid.shape
        seen = ~np.isnan(measured.reshape(frames, markers, sensor.cameras, -1)).any(axis=-1)
        d = points.shape[-1]
        return cls(
            points_m=np.where(valid[..., None], points, 0.0),
            covariances_m2=np.where(valid[..., None, None], cov, np.eye(d)),
            valid=valid,
            degenerate=(seen.sum(axis=-1) >= 2) & ~valid,
        )


def information_covariance(
    sensor: Sensor, measured: FloatArray, points_m: FloatArray
) -> FloatArray:
    """Covariances ``(T, M, D, D)`` of per-frame position fixes ``(T, M, D)`` from measurements
    ``(T, M, C, *Z)``: the inverse of the Fisher information of the cameras that saw the marker
    at the point, J = sum_c H_cᵀ H_c / sigma_c² (H_c = ``sensor.jacobian``, a camera's rows;
    the Gauss-Newton normal matrix of the reprojection error). NaN where the point is NaN or J
    is singular (fewer usable rows than D)."""
    frames, markers, d = points_m.shape
    size = 1
    for extent in sensor.measurement_shape:
        size *= extent
    known = np.asarray(np.isfinite(points_m).all(axis=-1))  # (T, M)
    safe = np.where(known[..., None], points_m, 0.0)
    H = sensor.jacobian(safe).reshape(frames, markers, -1, d)  # (T, M, R, D)
    seen = ~np.isnan(measured.reshape(frames, markers, -1))  # (T, M, R)
    weight = np.where(seen, 1.0 / np.repeat(sensor.noise_std, size) ** 2, 0.0)
    H = np.where(seen[..., None] & np.isfinite(H), H, 0.0)
    info = np.einsum("tmr,tmri,tmrj->tmij", weight, H, H)
    finite = known & np.isfinite(info).all(axis=(-2, -1))
    safe_info = np.where(finite[..., None, None], info, np.eye(d))
    good = finite & (np.linalg.eigvalsh(safe_info)[..., 0] > 1e-12 * np.abs(safe_info).max(
        axis=(-2, -1)))
    cov = np.linalg.inv(np.where(good[..., None, None], safe_info, np.eye(d)))
    return np.where(good[..., None, None], 0.5 * (cov + np.swapaxes(cov, -1, -2)), np.nan)
