"""The planar bearing camera: camera c at (x_c, y_c) measures the angle of the sight line,

    h_c(x) = atan2(y - y_c, x - x_c),  z_c = wrap(h_c(x) + v_c),  v_c ~ N(0, sigma_c^2),

    dh_c/dx = (-(y - y_c), x - x_c) / r_c^2,  r_c^2 = (x - x_c)^2 + (y - y_c)^2.

It sees a point that is not on it (h is undefined there), within +-fov/2 of its heading and
within its range. The log-likelihood is the wrapped Gaussian's, computed by the compiled kernel
of ``engine.filters.likelihood`` (the numbers every planar run has always given).

Triangulation (``triangulate``): the least-squares intersection of the bearing lines
n_cᵀ (p - camera_c) = 0, n_c = (-sin z_c, cos z_c). Position fixes (``position_fixes``, the
``kf`` filter's pseudo-measurements) weight each line by its Fisher information::

    residual ≈ r_c v_c,  J = sum_c n_c n_cᵀ / (sigma_c² r_c²),
    p = J⁻¹ sum_c n_c n_cᵀ camera_c / (sigma_c² r_c²),  Cov(p) ≈ J⁻¹

with the ranges r_c taken from a first, range-unweighted intersection. Fewer than two lines give
no fix; two or more (numerically) parallel lines are flagged degenerate, and so is a camera on
which the first intersection sits (its range, hence its weight, is undefined: it is left out).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from engine.geometry import BoolArray, FloatArray, bearings, in_field_of_view, wrap_angle
from engine.sensors.base import CAMERA_CLEARANCE_M, PositionFixes

if TYPE_CHECKING:  # the spec is only read, never imported at run time by the sensors
    from engine.spec import CameraSpec

SINGULAR_RCOND = 1e-12
"""A normal matrix whose eigenvalue ratio is below this gives no position fix."""


def _all_seeing(cameras: int, value: float) -> FloatArray:
    return np.full(cameras, value)


@dataclass(frozen=True)
class BearingCamera:
    """C planar bearing cameras: positions ``(C, 2)`` m, noise std ``(C,)`` rad; headings
    ``(C,)`` rad, fields of view ``(C,)`` rad and ranges ``(C,)`` m (default: all-seeing, the
    filters need only positions and noise)."""

    kind: ClassVar[str] = "bearing"
    measurement_shape: ClassVar[tuple[int, ...]] = ()
    measurement_name: ClassVar[str] = "bearings_rad"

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

    @classmethod
    def from_specs(
        cls, cameras: Sequence[CameraSpec], default_noise: float | None
    ) -> BearingCamera:
        """The cameras of a scene spec (``default_noise``: the scene's ``noise_std_rad``, for a
        camera without its own)."""
        noise = [default_noise if c.noise_std_rad is None else c.noise_std_rad for c in cameras]
        return cls(
            positions_m=np.array([c.position_m for c in cameras], dtype=float),
            noise_std_rad=np.array(noise, dtype=float),
            heading_rad=np.array([c.heading_rad for c in cameras], dtype=float),
            fov_rad=np.array([c.fov_rad for c in cameras], dtype=float),
            max_range_m=np.array(
                [np.inf if c.max_range_m is None else c.max_range_m for c in cameras], dtype=float
            ),
        )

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

    def triangulate(self, measured: FloatArray) -> FloatArray:
        """Least-squares intersection of the bearing lines, per frame and marker: bearings
        ``(T, M, C)`` -> ``(T, M, 2)``. p solves (sum n nᵀ) p = sum n nᵀ camera_c; NaN where
        fewer than two non-parallel lines exist."""
        observed = ~np.isnan(measured)
        z = np.where(observed, measured, 0.0)
        normals = np.stack([-np.sin(z), np.cos(z)], axis=-1) * observed[..., None]  # (T,M,C,2)
        a = np.einsum("tmci,tmcj->tmij", normals, normals)
        b = np.einsum("tmci,tmcj,cj->tmi", normals, normals, self.positions_m)
        det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
        good = det > 1e-6
        safe = np.where(good[..., None, None], a, np.eye(2))
        points = np.linalg.solve(safe, b[..., None])[..., 0]
        return np.where(good[..., None], points, np.nan)

    def position_fixes(self, measured: FloatArray) -> PositionFixes:
        """The Fisher-weighted intersections of every frame and marker (module docstring) from
        bearings ``(T, M, C)``: points ``(T, M, 2)``, covariances J⁻¹ ``(T, M, 2, 2)``."""
        cameras_m, noise_std_rad = self.positions_m, self.noise_std_rad
        observed = ~np.isnan(measured)
        z = np.where(observed, measured, 0.0)
        normals = np.stack([-np.sin(z), np.cos(z)], axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):  # zero noise: infinite weight
            first_w = np.where(observed, 1.0 / noise_std_rad**2, 0.0)
            first, _, first_ok = _intersect(normals, first_w, cameras_m)
            ranges = np.linalg.norm(first[..., None, :] - cameras_m, axis=-1)  # (T, M, C)
            on_camera = observed & first_ok[..., None] & (ranges <= CAMERA_CLEARANCE_M)
            usable = observed & first_ok[..., None] & ~on_camera
            w = np.where(
                usable, 1.0 / (noise_std_rad**2 * np.where(usable, ranges, 1.0) ** 2), 0.0
            )
            points, J, ok = _intersect(normals, w, cameras_m)
        valid = ok & first_ok & (usable.sum(axis=-1) >= 2)
        inverse = np.asarray(np.linalg.inv(J))
        cov = np.where(
            valid[..., None, None], 0.5 * (inverse + np.swapaxes(inverse, -1, -2)), np.eye(2)
        )
        points = np.where(valid[..., None], points, 0.0)
        degenerate = ((observed.sum(axis=-1) >= 2) & ~valid) | on_camera.any(axis=-1)
        return PositionFixes(points, cov, valid, degenerate)


def _intersect(
    normals: FloatArray, weights: FloatArray, cameras_m: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Solve (sum w n nᵀ) p = sum w n nᵀ camera; returns p ``(..., 2)``, the normal matrix
    ``(..., 2, 2)`` and whether it is well conditioned (eigenvalue ratio > SINGULAR_RCOND)."""
    A = np.einsum("...c,...ci,...cj->...ij", weights, normals, normals)
    b = np.einsum("...c,...ci,...cj,cj->...i", weights, normals, normals, cameras_m)
    finite = np.isfinite(A).all(axis=(-2, -1))
    safe = np.where(finite[..., None, None], A, np.eye(2))
    eig = np.linalg.eigvalsh(safe)
    good = finite & (eig[..., 0] > SINGULAR_RCOND * eig[..., 1]) & (eig[..., 0] > 0.0)
    A_safe = np.where(good[..., None, None], A, np.eye(2))
    p = np.linalg.solve(A_safe, np.where(good[..., None], b, 0.0)[..., None])[..., 0]
    return p, A_safe, good
