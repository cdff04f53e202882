"""The planar bearing camera: camera c at (x_c, y_c) measures the angle of the sight line,

    h_c(x) = atan2(y - y_c, x - x_c),  z_c = wrap(h_c(x) + v_c),  v_c ~ N(0, sigma_c^2),

    dh_c/dx = (-(y - y_c), x - x_c) / r_c^2,  r_c^2 = (x - x_c)^2 + (y - y_c)^2.

It sees a point that is not on it (h is undefined there), within +-fov/2 of its heading and
within its range. The log-likelihood is the wrapped Gaussian's, computed by the compiled kernel
of ``engine.filters.likelihood`` (the numbers every planar run has always given).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from engine.geometry import BoolArray, FloatArray, bearings, in_field_of_view, wrap_angle
from engine.sensors.base import CAMERA_CLEARANCE_M


def _all_seeing(cameras: int, value: float) -> FloatArray:
    return np.full(cameras, value)


@dataclass(frozen=True)
class BearingCamera:
    """C planar bearing cameras: positions ``(C, 2)`` m, noise std ``(C,)`` rad; headings
    ``(C,)`` rad, fields of view ``(C,)`` rad and ranges ``(C,)`` m (default: all-seeing, the
    filters need only positions and noise)."""

    kind: ClassVar[str] = "bearing"
    measurement_shape: ClassVar[tuple[int, ...]] = ()

    positions_m: FloatArray
    noise_std_rad: FloatArray
    heading_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    fov_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    max_range_m: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        c = self.positions_m.shape[0]
        for name, default in (("heading_rad", 0.0), ("fov_rad", 2 * np.pi),
                              ("max_range_m", np.inf)):
            if getattr(self, name).size == 0:
                object.__setattr__(self, name, _all_seeing(c, default))

    @property
    def dimension(self) -> int:
        """D = 2: a bearing camera measures points of the plane."""
        return 2

    @property
    def cameras(self) -> int:
        """C."""
        return int(self.positions_m.shape[0])

    @property
    def noise_std(self) -> FloatArray:
        """``(C,)`` bearing noise std in rad."""
        return self.noise_std_rad

    def _offsets(self, points_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(dx, dy) = point - camera, each ``(..., M, C)``."""
        dx = points_m[..., 0, None] - self.positions_m[:, 0]
        dy = points_m[..., 1, None] - self.positions_m[:, 1]
        return dx, dy

    def project(self, points_m: FloatArray) -> FloatArray:
        """Bearings ``(..., M, C)`` in (-pi, pi] of points ``(..., M, 2)``; NaN on a camera.

        C-ordered (``engine.geometry.bearings``): the UKF's sums over sigma points (einsum)
        run in memory order, so the layout fixes their rounding."""
        return bearings(points_m, self.positions_m)

    def jacobian(self, points_m: FloatArray) -> FloatArray:
        """dh_c/d(x, y) = (-dy, dx) / r^2: ``(..., M, C, 2)`` (non-finite on a camera)."""
        dx, dy = self._offsets(points_m)
        r2 = dx * dx + dy * dy
        r2 = np.where(r2 == 0.0, np.nan, r2)  # on the camera: NaN, without a 0/0 warning
        out = np.empty((*dx.shape, 2))
        out[..., 0] = -dy / r2
        out[..., 1] = dx / r2
        return out

    def singular(self, points_m: FloatArray) -> BoolArray:
        """``(..., M, C)``: the point is within ``CAMERA_CLEARANCE_M`` of the camera."""
        dx, dy = self._offsets(points_m)
        return np.asarray(np.hypot(dx, dy) <= CAMERA_CLEARANCE_M)

    def visible(self, points_m: FloatArray) -> BoolArray:
        """``(..., M, C)``: not on the camera, within +-fov/2 of its heading, within range."""
        angle = self.project(points_m)
        distance = np.linalg.norm(points_m[..., :, None, :] - self.positions_m, axis=-1)
        in_view = in_field_of_view(np.nan_to_num(angle), self.heading_rad, self.fov_rad)
        return np.asarray(~np.isnan(angle) & in_view & (distance <= self.max_range_m))

    def residual(self, measured: FloatArray, predicted: FloatArray) -> FloatArray:
        """wrap(z - h) in (-pi, pi]."""
        return wrap_angle(measured - predicted)

    def sample_mean(self, samples: FloatArray, weights: FloatArray) -> FloatArray:
        """Weighted mean of bearings ``(M, S, C)`` over S, taken relative to the first sample
        so that values straddling +-pi average correctly: ``(M, C)``."""
        ref = samples[:, 0]
        return wrap_angle(ref + np.einsum("i,mic->mc", weights, wrap_angle(samples - ref[:, None])))

    def log_likelihood(self, positions_m: FloatArray, measured: FloatArray) -> FloatArray:
        """-1/2 sum_c [wrap(z_c - h_c(x)) / sigma_c]^2 over the cameras that saw each marker:
        positions ``(N, M, 2)``, bearings ``(M, C)`` (NaN: not seen) -> ``(N, M)``."""
        # Imported here: engine.filters imports the sensors (engine.filters.base), and the
        # kernel must stay in its file (numba's cache tracks a kernel's own file).
        from engine.filters.likelihood import bearing_log_likelihood

        return bearing_log_likelihood(positions_m, measured, self.positions_m, self.noise_std_rad)
