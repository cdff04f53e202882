"""The pinhole camera of a motion-capture system, in OpenCV's conventions exactly: camera c
reports the pixel centroid of a marker's blob,

    x_cam = R_c x + t_c                      (world to camera; x right, y down, z forward)
    (a, b) = (x_cam / z_cam, y_cam / z_cam),  r^2 = a^2 + b^2
    radial = 1 + k1 r^2 + k2 r^4 + k3 r^6      (Brown-Conrady, OpenCV's order k1 k2 p1 p2 k3)
    a' = a radial + 2 p1 a b + p2 (r^2 + 2 a^2)
    b' = b radial + p1 (r^2 + 2 b^2) + 2 p2 a b
    h_c(x) = (f_x a' + c_x, f_y b' + c_y),    z_c = h_c(x) + v_c,  v_c ~ N(0, sigma_c^2 I_2),

which is ``cv2.projectPoints`` (``tests/engine/test_pinhole.py`` holds it to 1e-9 px). h is
defined in front of the camera only (z_cam > ``CAMERA_CLEARANCE_M``; NaN elsewhere). The
Jacobian is the chain

    dh/dx = diag(f_x, f_y) [d(a', b')/d(a, b)] [[1/z, 0, -a/z], [0, 1/z, -b/z]] R_c,

    with rho = d radial / d(r^2) = k1 + 2 k2 r^2 + 3 k3 r^4:
    da'/da = radial + 2 a^2 rho + 2 p1 b + 6 p2 a,   da'/db = db'/da = 2 a b rho + 2 p1 a + 2 p2 b,
    db'/db = radial + 2 b^2 rho + 6 p1 b + 2 p2 a.

A camera sees a point in front of it that projects inside the image [0, w) x [0, h), within
range, and on the lens' monotonic branch (the radial map r -> r radial(r) still increasing
there: beyond its first turn a distorted lens folds points from outside the field of view back
into the image, which no real camera images). Occluders are tested elsewhere.

``undistort`` inverts the distortion by OpenCV's fixed-point iteration (``cv2.undistortPoints``);
``triangulate`` is the industry's per-frame reconstruction: undistort, the linear DLT of every
camera that saw the marker, then Gauss-Newton on the reprojection error. The particle filters'
likelihood is the compiled kernel of ``engine.sensors.pinhole_kernel``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from engine.geometry import BoolArray, FloatArray
from engine.sensors.base import CAMERA_CLEARANCE_M, PositionFixes
from engine.sensors.pinhole_kernel import (
    accumulate_log_likelihood,
    pack_cameras,
    triangulate_points,
)

if TYPE_CHECKING:  # the spec is only read, never imported at run time by the sensors
    from engine.spec import PinholeCameraSpec

DEFAULT_NOISE_STD_PX = 0.3
"""Centroid noise std of a camera that gives none (and a scene that gives none)."""

UNDISTORT_ITERATIONS = 20
"""Fixed-point iterations of ``undistort`` (OpenCV's default is 5: enough for mild lenses; 20
converge to rounding for the distortions a mocap lens has)."""

TRIANGULATION_UNDISTORT_ITERATIONS = 5
"""Fixed-point iterations of the undistortion that starts ``triangulate`` (OpenCV's default):
the DLT needs a start only, Gauss-Newton then fits the full distorted model, so more
iterations change the result by rounding only and cost the most time of the triangulation."""

GAUSS_NEWTON_STEPS = 5
"""At most this many Gauss-Newton steps of ``triangulate`` after the linear DLT."""

GAUSS_NEWTON_TOLERANCE_M = 1e-9
"""``triangulate`` stops after a Gauss-Newton step shorter than this (from the DLT's start at
sub-pixel noise, typically the second or third step; the covariance is then H^-1 at the point
before that last step, a nanometre away)."""

SINGULAR_RELATIVE = 1e-12
"""A normal matrix whose determinant is below this times its trace cubed is singular (parallel
sight lines): no point."""

_UP_PARALLEL_SINE = 1e-9


def look_at_rotation(
    position_m: FloatArray | Sequence[float],
    target_m: FloatArray | Sequence[float],
    up: FloatArray | Sequence[float] = (0.0, 0.0, 1.0),
) -> FloatArray:
    """World-to-camera rotation R ``(..., 3, 3)`` of a camera at ``position_m`` looking at
    ``target_m`` with the world direction ``up`` up in the image, OpenCV's camera axes:

        z = (target - position) / |.|   (forward),  x = z x up / |.|   (right),  y = z x x (down);

    R's rows are x, y, z. Broadcasts over leading axes. ValueError where up is parallel to the
    view direction (no "right" then) or the target is the position."""
    position = np.asarray(position_m, dtype=float)
    view = np.asarray(target_m, dtype=float) - position
    up_vector = np.broadcast_to(np.asarray(up, dtype=float), view.shape)
    view_norm = np.linalg.norm(view, axis=-1, keepdims=True)
    if np.any(view_norm == 0.0):
        raise ValueError("look_at_rotation: the target is the camera position")
    forward = view / view_norm
    right = np.cross(forward, up_vector)
    right_norm = np.linalg.norm(right, axis=-1, keepdims=True)
    up_norm = np.linalg.norm(up_vector, axis=-1, keepdims=True)
    if np.any(right_norm <= _UP_PARALLEL_SINE * up_norm):
        raise ValueError("look_at_rotation: up is parallel to the view direction")
    right = right / right_norm
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=-2)


def rodrigues_rotation(rvec: FloatArray | Sequence[float]) -> FloatArray:
    """The rotation matrix ``(..., 3, 3)`` of Rodrigues vectors ``(..., 3)`` (axis times angle in
    rad), as ``cv2.Rodrigues``: scipy's ``Rotation.from_rotvec``."""
    vectors = np.asarray(rvec, dtype=float)
    matrices = Rotation.from_rotvec(vectors.reshape(-1, 3)).as_matrix()
    return np.asarray(matrices.reshape(*vectors.shape[:-1], 3, 3), dtype=float)


def _per_camera(value: FloatArray, cameras: int, tail: tuple[int, ...], name: str) -> FloatArray:
    array = np.ascontiguousarray(value, dtype=float)
    if array.shape != (cameras, *tail):
        raise ValueError(f"PinholeCamera.{name}: expected shape {(cameras, *tail)}, "
                         f"got {array.shape}")
    return array


@dataclass(frozen=True)
class PinholeCamera:
    """C pinhole cameras (module docstring), all arrays over C: world-to-camera ``rotation``
    ``(C, 3, 3)`` and ``translation_m`` ``(C, 3)``, ``focal_px`` ``(C, 2)`` (fx, fy),
    ``principal_point_px`` ``(C, 2)`` (cx, cy), ``image_size_px`` ``(C, 2)`` (width, height),
    ``distortion`` ``(C, 5)`` (k1, k2, p1, p2, k3; default none), ``noise_std_px`` ``(C,)``
    (default 0.3), ``max_range_m`` ``(C,)`` (default inf: no limit)."""

    kind: ClassVar[str] = "pinhole"
    measurement_shape: ClassVar[tuple[int, ...]] = (2,)
    measurement_name: ClassVar[str] = "centroids_px"

    rotation: FloatArray
    translation_m: FloatArray
    focal_px: FloatArray
    principal_point_px: FloatArray
    image_size_px: FloatArray
    distortion: FloatArray = field(default_factory=lambda: np.zeros(0))
    noise_std_px: FloatArray = field(default_factory=lambda: np.zeros(0))
    max_range_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    _table: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c = np.shape(self.rotation)[0]
        defaults = {"distortion": np.zeros((c, 5)),
                    "noise_std_px": np.full(c, DEFAULT_NOISE_STD_PX),
                    "max_range_m": np.full(c, np.inf)}
        for name, default in defaults.items():
            if np.size(getattr(self, name)) == 0:
                object.__setattr__(self, name, default)
        for name, tail in (("rotation", (3, 3)), ("translation_m", (3,)), ("focal_px", (2,)),
                           ("principal_point_px", (2,)), ("image_size_px", (2,)),
                           ("distortion", (5,)), ("noise_std_px", ()), ("max_range_m", ())):
            object.__setattr__(self, name, _per_camera(getattr(self, name), c, tail, name))
        table = pack_cameras(self.rotation, self.translation_m, self.focal_px,
                             self.principal_point_px, self.distortion)
        object.__setattr__(self, "_table", table)

    @classmethod
    def from_specs(
        cls, cameras: Sequence[PinholeCameraSpec], default_noise: float | None
    ) -> PinholeCamera:
        """The cameras of a scene spec: pose from ``rotation_rodrigues`` + ``translation_m``
        (OpenCV extrinsics) or ``position_m`` + ``look_at_m`` + ``up`` (``look_at_rotation``,
        t = -R position); a camera's ``noise_std_px``, else ``default_noise``, else 0.3 px."""
        rotations, translations = [], []
        for spec in cameras:
            if spec.rotation_rodrigues is not None and spec.translation_m is not None:
                rotation = rodrigues_rotation(spec.rotation_rodrigues)
                translation = np.asarray(spec.translation_m, dtype=float)
            elif spec.position_m is not None and spec.look_at_m is not None:
                rotation = look_at_rotation(spec.position_m, spec.look_at_m, spec.up)
                translation = -rotation @ np.asarray(spec.position_m, dtype=float)
            else:
                raise ValueError("a pinhole camera needs position_m + look_at_m or "
                                 "rotation_rodrigues + translation_m")
            rotations.append(rotation)
            translations.append(translation)
        fallback = DEFAULT_NOISE_STD_PX if default_noise is None else default_noise
        return cls(
            rotation=np.array(rotations),
            translation_m=np.array(translations),
            focal_px=np.array([spec.focal_lengths_px for spec in cameras], dtype=float),
            principal_point_px=np.array([spec.principal_point for spec in cameras], dtype=float),
            image_size_px=np.array([spec.image_size_px for spec in cameras], dtype=float),
            distortion=np.array([spec.distortion for spec in cameras], dtype=float),
            noise_std_px=np.array(
                [fallback if spec.noise_std_px is None else spec.noise_std_px for spec in cameras],
                dtype=float,
            ),
            max_range_m=np.array(
                [np.inf if spec.max_range_m is None else spec.max_range_m for spec in cameras],
                dtype=float,
            ),
        )

    @property
    def positions_m(self) -> FloatArray:
        """``(C, 3)`` camera centres -R^T t."""
        return np.asarray(-np.einsum("cji,cj->ci", self.rotation, self.translation_m))

    @property
    def dimension(self) -> int:
        """D = 3."""
        return 3

    @property
    def cameras(self) -> int:
        """C."""
        return int(self.rotation.shape[0])

    @property
    def noise_std(self) -> FloatArray:
        """``(C,)`` centroid noise std in px (each image coordinate)."""
        return self.noise_std_px

    def camera_coordinates(self, points_m: FloatArray) -> FloatArray:
        """x_cam = R_c x + t_c of points ``(..., M, 3)``: ``(..., M, C, 3)``."""
        points = np.asarray(points_m, dtype=float)
        return np.asarray(
            np.einsum("cij,...mj->...mci", self.rotation, points) + self.translation_m
        )

    def _normalised(
        self, points_m: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """(a, b, 1 / z_cam, in front), each ``(..., M, C)``; NaN but ``in front`` behind the
        camera."""
        xc = self.camera_coordinates(points_m)
        z = xc[..., 2]
        front = np.asarray(z > CAMERA_CLEARANCE_M)
        inverse = np.divide(1.0, z, out=np.full(z.shape, np.nan), where=front)
        return xc[..., 0] * inverse, xc[..., 1] * inverse, inverse, front

    def _distortion_terms(self) -> tuple[FloatArray, ...]:
        k1, k2, p1, p2, k3 = (self.distortion[:, i] for i in range(5))
        return k1, k2, p1, p2, k3

    def project(self, points_m: FloatArray) -> FloatArray:
        """Pixel centroids ``(..., M, C, 2)`` of points ``(..., M, 3)`` (module docstring, as
        ``cv2.projectPoints``); NaN where the point is not in front of the camera."""
        a, b, _, _ = self._normalised(points_m)
        k1, k2, p1, p2, k3 = self._distortion_terms()
        r2 = a * a + b * b
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        ab2 = 2.0 * a * b
        xd = a * radial + p1 * ab2 + p2 * (r2 + 2.0 * a * a)
        yd = b * radial + p1 * (r2 + 2.0 * b * b) + p2 * ab2
        out = np.empty((*a.shape, 2))
        out[..., 0] = self.focal_px[:, 0] * xd + self.principal_point_px[:, 0]
        out[..., 1] = self.focal_px[:, 1] * yd + self.principal_point_px[:, 1]
        return out

    def jacobian(self, points_m: FloatArray) -> FloatArray:
        """dh_c/dx ``(..., M, C, 2, 3)`` (module docstring's chain, distortion included); NaN
        where the point is not in front of the camera."""
        a, b, inverse, _ = self._normalised(points_m)
        k1, k2, p1, p2, k3 = self._distortion_terms()
        r2 = a * a + b * b
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        slope = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d(r^2), times 2
        dxa = radial + a * a * slope + 2.0 * p1 * b + 6.0 * p2 * a
        dxb = a * b * slope + 2.0 * p1 * a + 2.0 * p2 * b
        dya = a * b * slope + 2.0 * p1 * a + 2.0 * p2 * b
        dyb = radial + b * b * slope + 6.0 * p1 * b + 2.0 * p2 * a
        fx, fy = self.focal_px[:, 0], self.focal_px[:, 1]
        # d(u, v)/d(x_cam): rows fx (dxa, dxb) P, fy (dya, dyb) P, P = [[1, 0, -a], [0, 1, -b]]/z
        camera = np.empty((*a.shape, 2, 3))
        camera[..., 0, 0] = fx * dxa * inverse
        camera[..., 0, 1] = fx * dxb * inverse
        camera[..., 0, 2] = -fx * (dxa * a + dxb * b) * inverse
        camera[..., 1, 0] = fy * dya * inverse
        camera[..., 1, 1] = fy * dyb * inverse
        camera[..., 1, 2] = -fy * (dya * a + dyb * b) * inverse
        return np.asarray(np.einsum("...czk,ckj->...czj", camera, self.rotation))

    def singular(self, points_m: FloatArray) -> BoolArray:
        """``(..., M, C)``: the point is not in front of the camera (z_cam <= clearance)."""
        return np.asarray(self.camera_coordinates(points_m)[..., 2] <= CAMERA_CLEARANCE_M)

    def visible(self, points_m: FloatArray) -> BoolArray:
        """``(..., M, C)``: in front, on the lens' monotonic branch, projecting inside
        [0, w) x [0, h), within range (module docstring)."""
        xc = self.camera_coordinates(points_m)
        front = xc[..., 2] > CAMERA_CLEARANCE_M
        pixels = self.project(points_m)
        u, v = pixels[..., 0], pixels[..., 1]
        width, height = self.image_size_px[:, 0], self.image_size_px[:, 1]
        inside = (u >= 0.0) & (u < width) & (v >= 0.0) & (v < height)  # False where NaN
        a, b, _, _ = self._normalised(points_m)
        k1, k2, _, _, k3 = self._distortion_terms()
        r2 = a * a + b * b
        # d/dr [r radial(r)] = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6
        monotonic = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + 7.0 * k3 * r2)) > 0.0
        in_range = np.linalg.norm(xc, axis=-1) <= self.max_range_m
        return np.asarray(front & inside & monotonic & in_range)

    def residual(self, measured: FloatArray, predicted: FloatArray) -> FloatArray:
        """z - h(x), in px."""
        return np.asarray(measured - predicted)

    def sample_mean(self, samples: FloatArray, weights: FloatArray) -> FloatArray:
        """Weighted mean of centroids ``(M, S, C, 2)`` over S: ``(M, C, 2)``."""
        return np.asarray(np.einsum("s,mscz->mcz", weights, samples))

    def log_likelihood(self, positions_m: FloatArray, measured: FloatArray) -> FloatArray:
        """-1/2 sum_c |z_c - h_c(x)|^2 / sigma_c^2 over the cameras that saw each marker
        (both coordinates; -inf for a particle behind a camera that saw it): positions
        ``(N, M, 3)``, centroids ``(M, C, 2)`` (NaN: not seen) -> ``(N, M)``, compiled
        (``engine.sensors.pinhole_kernel``)."""
        n, markers, _ = positions_m.shape
        self._check_measured(measured, (markers, self.cameras, 2))
        out = np.empty((n, markers))
        accumulate_log_likelihood(
            np.asarray(positions_m, dtype=float),
            np.ascontiguousarray(measured, dtype=float),
            self._table,
            -0.5 / self.noise_std_px**2,
            out,
        )
        return out

    @staticmethod
    def _check_measured(measured: FloatArray, shape: tuple[int, ...]) -> None:
        """The compiled kernels index cameras unchecked: the shape must be right."""
        if np.shape(measured) != shape:
            raise ValueError(f"centroids of shape {shape} expected, got {np.shape(measured)}")

    def undistort(self, pixels: FloatArray, iterations: int = UNDISTORT_ITERATIONS) -> FloatArray:
        """Normalised image coordinates (a, b) ``(..., C, 2)`` of pixel centroids
        ``(..., C, 2)`` (camera c on the second-last axis; NaN stays NaN): OpenCV's fixed point
        (``cv2.undistortPoints`` with ``iterations`` count-only iterations), from
        (a0, b0) = ((u - c_x) / f_x, (v - c_y) / f_y):

            (a, b) <- ((a0, b0) - tangential(a, b)) / radial(a, b);

        where radial turns negative, OpenCV's guard: the distorted coordinates are kept."""
        pixels = np.asarray(pixels, dtype=float)
        a0 = (pixels[..., 0] - self.principal_point_px[:, 0]) / self.focal_px[:, 0]
        b0 = (pixels[..., 1] - self.principal_point_px[:, 1]) / self.focal_px[:, 1]
        k1, k2, p1, p2, k3 = self._distortion_terms()
        a, b = a0.copy(), b0.copy()
        stopped = np.zeros(a.shape, dtype=bool)
        for _ in range(iterations):
            r2 = a * a + b * b
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            stopped |= radial < 0.0
            inverse = 1.0 / radial
            ab2 = 2.0 * a * b
            a_next = (a0 - (p1 * ab2 + p2 * (r2 + 2.0 * a * a))) * inverse
            b_next = (b0 - (p1 * (r2 + 2.0 * b * b) + p2 * ab2)) * inverse
            a = np.where(stopped, a0, a_next)
            b = np.where(stopped, b0, b_next)
        return np.stack([a, b], axis=-1)

    def triangulate(self, measured: FloatArray) -> FloatArray:
        """Positions ``(T, M, 3)`` from centroids ``(T, M, C, 2)`` per frame and marker
        (``triangulate_with_covariance``); NaN where fewer than 2 cameras saw the marker."""
        return self.triangulate_with_covariance(measured)[0]

    def triangulate_with_covariance(self, measured: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-frame, per-marker triangulation of centroids ``(T, M, C, 2)`` (NaN: not seen),
        vectorised over T x M: points ``(T, M, 3)`` and their Gauss-Newton covariances
        ``(T, M, 3, 3)`` (NaN where fewer than 2 cameras saw the marker or their sight lines
        are parallel).

        1. Undistort every centroid to (a_c, b_c) (``undistort``, with
           ``TRIANGULATION_UNDISTORT_ITERATIONS``).
        2. Linear DLT: with P_c = [R_c | t_c] (rows P_c^1..3), each seeing camera gives the
           rows (a_c P_c^3 - P_c^1) X~ = 0 and (b_c P_c^3 - P_c^2) X~ = 0 in X~ = (x, 1);
           their least-squares solution in x (3 x 3 normal equations).
        3. Up to ``GAUSS_NEWTON_STEPS`` steps (until one is shorter than
           ``GAUSS_NEWTON_TOLERANCE_M``) on the reprojection error sum_c |z_c - h_c(x)|^2 /
           sigma_c^2: x <- x + H^-1 g, H = sum_c J_c^T J_c / sigma_c^2, g = sum_c J_c^T (z_c -
           h_c(x)) / sigma_c^2, J_c = ``jacobian`` (a camera the point is behind of is left
           out of the step).
        The covariance is H^-1 at the final point (the inverse Fisher information of the
        cameras that saw it; NaN where fewer than 2 cameras are in front of the final point).
        A singular matrix is one with det <= ``SINGULAR_RELATIVE`` trace^3. Compiled, one
        point at a time (``engine.sensors.pinhole_kernel.triangulate_points``)."""
        measured = np.asarray(measured, dtype=float)
        frames, markers = measured.shape[:2]
        cameras = self.cameras
        self._check_measured(measured, (frames, markers, cameras, 2))
        points = np.empty((frames * markers, 3))
        covariance = np.empty((frames * markers, 3, 3))
        triangulate_points(
            np.ascontiguousarray(measured.reshape(frames * markers, cameras, 2)),
            self._table,
            1.0 / self.noise_std_px,
            TRIANGULATION_UNDISTORT_ITERATIONS,
            GAUSS_NEWTON_STEPS,
            GAUSS_NEWTON_TOLERANCE_M,
            SINGULAR_RELATIVE,
            points,
            covariance,
        )
        return points.reshape(frames, markers, 3), covariance.reshape(frames, markers, 3, 3)

    def position_fixes(self, measured: FloatArray) -> PositionFixes:
        """Per-frame position fixes of centroids ``(T, M, C, 2)``: the ``triangulate`` points
        with their Gauss-Newton covariances H^-1 (``triangulate_with_covariance``, the inverse
        Fisher information of the cameras that saw the marker, as
        ``PositionFixes.of_triangulation`` computes it, without a second pass); valid where
        both are finite, degenerate where two or more cameras saw the marker but not."""
        points, covariance = self.triangulate_with_covariance(measured)
        valid: BoolArray = np.asarray(
            np.isfinite(points).all(axis=-1) & np.isfinite(covariance).all(axis=(-2, -1))
        )
        seen = ~np.isnan(np.asarray(measured, dtype=float)).any(axis=-1)
        return PositionFixes(
            points_m=np.where(valid[..., None], points, 0.0),
            covariances_m2=np.where(valid[..., None, None], covariance, np.eye(3)),
            valid=valid,
            degenerate=(seen.sum(axis=-1) >= 2) & ~valid,
        )
