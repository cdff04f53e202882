"""3D occluders (boxes, planar polygons) and marker self-occlusion: pure array functions.

A camera at ``c`` sees a point ``p`` unless the *open* sight segment
``x(s) = c + s (p - c)``, ``0 < s < 1``, meets an occluder. The ends never count: a marker on
a panel or on a box face is seen from its own side, a camera on a face sees out of it.

Rules (chosen once, the simulation and the tests follow them):

- **Box** (centre ``b``, full edge lengths ``(sx, sy, sz)``, yaw ``psi`` about z): the
  *closed* box. In the box frame ``o = R(psi)^T (c - b)``, ``d = R(psi)^T (p - c)``, the slab
  method gives the line's parameter interval inside the box
  ``[s_in, s_out] = [max_i min(t1_i, t2_i), min_i max(t1_i, t2_i)]``,
  ``t{1,2}_i = (-+h_i - o_i) / d_i`` (``h = size / 2``; a direction parallel to a slab keeps
  the whole line when ``|o_i| <= h_i``, none otherwise). Hidden when ``s_in <= s_out`` and
  ``s_in < 1`` and ``s_out > 0``. So a marker *inside* a box is hidden (the segment's last
  stretch is in the box), a marker on a face is seen from outside that face and hidden through
  the box, and a sight line grazing an edge or a face (touching the closed box) is hidden.
- **Polygon** (3+ coplanar vertices, convex or not, simple): plane through the vertices'
  centroid ``o`` with unit normal ``n`` (the best-fit plane: smallest singular vector). The
  segment crosses the plane at ``s = n.(o - c) / n.(p - c)``; hidden when ``0 < s < 1``
  strictly and the crossing point, projected on the plane's two main axes, is inside the
  polygon by the crossing-number (even-odd) rule. A sight line lying in the polygon's plane
  (``n.(p - c) = 0``) is not hidden: a panel has no thickness. A crossing exactly on a polygon
  edge is decided by the rounding of the even-odd rule.
- A NaN point (no truth) is never occluded.

Self-occlusion: a marker with unit normal ``n`` at ``p`` faces away from camera ``c`` when the
angle between ``n`` and ``c - p`` exceeds the half-angle, ``degrees(arccos(n.(c-p)/|c-p|)) >
half_angle_deg``. A NaN (or zero) normal never faces away (omnidirectional marker).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.geometry import BoolArray, FloatArray

IntArray = NDArray[np.int64]

# Largest temporary of one chunk of ``occluded`` (bytes): rows are processed in chunks so that
# the (rows, C, K + P * Vmax) float temporaries stay below this.
_CHUNK_BYTES = 200 * 2**20


def _yaw_matrices(yaw_rad: FloatArray) -> FloatArray:
    """Rotations about z, ``(K, 3, 3)``: body-to-world R(psi)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [
            np.stack([c, -s, zero], axis=-1),
            np.stack([s, c, zero], axis=-1),
            np.stack([zero, zero, one], axis=-1),
        ],
        axis=-2,
    )


def _plane_frame(vertices_m: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Best-fit plane of ``(V, 3)`` vertices: centroid ``(3,)``, in-plane axes ``(2, 3)``
    (the two main axes, largest spread first) and unit normal ``(3,)`` (smallest)."""
    centroid = vertices_m.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices_m - centroid)
    return centroid, vt[:2], vt[2]


def polygon_plane_error(vertices_m: ArrayLike) -> float:
    """Largest distance (m) of a vertex to the vertices' best-fit plane.

    The plane passes through the centroid with the normal the smallest right singular vector
    of the centred vertices (total least squares); 0 for exactly coplanar vertices.
    """
    vertices = np.asarray(vertices_m, dtype=float)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise ValueError(f"a polygon needs (V >= 3, 3) vertices, got shape {vertices.shape}")
    centroid, _, normal = _plane_frame(vertices)
    return float(np.max(np.abs((vertices - centroid) @ normal)))


@dataclass(frozen=True)
class Occluders3D:
    """Boxes and planar polygons that cut lines of sight (rules: module docstring).

    box_centre_m ``(K, 3)``, box_size_m ``(K, 3)`` (full edge lengths), box_yaw_rad ``(K,)``
    (rotation about z, counter-clockwise seen from +z); polygon_vertices_m ``(P, Vmax, 3)``
    padded with NaN after each polygon's polygon_vertex_counts ``(P,)`` vertices.
    """

    box_centre_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    box_size_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    box_yaw_rad: FloatArray = field(default_factory=lambda: np.zeros(0))
    polygon_vertices_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    polygon_vertex_counts: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        k = len(self.box_centre_m)
        if (
            self.box_centre_m.shape != (k, 3)
            or self.box_size_m.shape != (k, 3)
            or self.box_yaw_rad.shape != (k,)
        ):
            raise ValueError("boxes: centre (K, 3), size (K, 3) and yaw (K,) must agree")
        if np.any(self.box_size_m < 0):
            raise ValueError("boxes: sizes must be >= 0")
        p = len(self.polygon_vertices_m)
        if (
            self.polygon_vertices_m.ndim != 3
            or self.polygon_vertices_m.shape[2] != 3
            or self.polygon_vertex_counts.shape != (p,)
        ):
            raise ValueError("polygons: vertices (P, Vmax, 3) and counts (P,) must agree")
        vmax = self.polygon_vertices_m.shape[1]
        if np.any(self.polygon_vertex_counts < 3) or np.any(self.polygon_vertex_counts > vmax):
            raise ValueError("polygons: each needs 3..Vmax vertices")

    @classmethod
    def empty(cls) -> Occluders3D:
        """No occluder: every sight line is clear."""
        return cls()

    @classmethod
    def from_boxes_and_polygons(
        cls,
        boxes: Sequence[tuple[ArrayLike, ArrayLike, float]] = (),
        polygons: Sequence[ArrayLike] = (),
    ) -> Occluders3D:
        """From ``(centre_m (3,), size_m (3,), yaw_rad)`` boxes and ``(V, 3)`` polygons.

        Polygons are not checked for coplanarity here (``polygon_plane_error`` is the check the
        spec applies); they are padded with NaN to the longest one.
        """
        centres = np.array([np.asarray(b[0], dtype=float) for b in boxes]).reshape(-1, 3)
        sizes = np.array([np.asarray(b[1], dtype=float) for b in boxes]).reshape(-1, 3)
        yaws = np.array([float(b[2]) for b in boxes], dtype=float).reshape(-1)
        arrays = [np.asarray(v, dtype=float) for v in polygons]
        for vertices in arrays:
            if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
                raise ValueError(
                    f"a polygon needs (V >= 3, 3) vertices, got shape {vertices.shape}"
                )
        vmax = max((len(v) for v in arrays), default=3)
        padded = np.full((len(arrays), vmax, 3), np.nan)
        for i, vertices in enumerate(arrays):
            padded[i, : len(vertices)] = vertices
        counts = np.array([len(v) for v in arrays], dtype=np.int64)
        return cls(centres, sizes, yaws, padded, counts)

    @property
    def count(self) -> int:
        """Number of occluders (boxes + polygons)."""
        return len(self.box_centre_m) + len(self.polygon_vertices_m)

    def _polygon_planes(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Per polygon: origin ``(P, 3)``, normal ``(P, 3)``, in-plane axes ``(P, 2, 3)`` and
        the 2D edges' start and end points ``(P, Vmax, 2)`` (NaN past the vertex count)."""
        p, vmax = self.polygon_vertices_m.shape[:2]
        origin = np.zeros((p, 3))
        normal = np.zeros((p, 3))
        axes = np.zeros((p, 2, 3))
        start = np.full((p, vmax, 2), np.nan)
        end = np.full((p, vmax, 2), np.nan)
        for i in range(p):
            n = int(self.polygon_vertex_counts[i])
            vertices = self.polygon_vertices_m[i, :n]
            origin[i], axes[i], normal[i] = _plane_frame(vertices)
            flat = (vertices - origin[i]) @ axes[i].T
            start[i, :n] = flat
            end[i, :n] = np.roll(flat, -1, axis=0)
        return origin, normal, axes, start, end

    def occluded(self, points_m: FloatArray, cameras_m: FloatArray) -> BoolArray:
        """Whether the open segment camera -> point meets an occluder: ``(..., M, C)`` bool.

        points_m ``(..., M, 3)``, cameras_m ``(C, 3)``. Vectorised over every point, camera and
        occluder; chunked over points so that temporaries stay under about 200 MB.
        """
        points = np.asarray(points_m, dtype=float)
        cameras = np.asarray(cameras_m, dtype=float).reshape(-1, 3)
        lead = points.shape[:-1]
        flat = points.reshape(-1, 3)
        c = len(cameras)
        hidden = np.zeros((len(flat), c), dtype=bool)
        if self.count == 0 or len(flat) == 0 or c == 0:
            return hidden.reshape(*lead, c)
        k = len(self.box_centre_m)
        vmax = self.polygon_vertices_m.shape[1]
        width = 3 * k + len(self.polygon_vertices_m) * (vmax + 3)
        rows = max(1, _CHUNK_BYTES // (8 * 8 * c * max(width, 1)))
        planes = self._polygon_planes() if len(self.polygon_vertices_m) else None
        box_frames = _yaw_matrices(self.box_yaw_rad)
        for lo in range(0, len(flat), rows):
            chunk = flat[lo : lo + rows]
            direction = chunk[:, None, :] - cameras  # (L, C, 3)
            hit = np.zeros(direction.shape[:2], dtype=bool)
            if k:
                hit |= self._boxes_hit(cameras, direction, box_frames).any(axis=-1)
            if planes is not None:
                hit |= _polygons_hit(cameras, direction, *planes).any(axis=-1)
            hidden[lo : lo + rows] = hit
        return hidden.reshape(*lead, c)

    def _boxes_hit(
        self, cameras: FloatArray, direction: FloatArray, frames: FloatArray
    ) -> BoolArray:
        """Slab test of every segment against every box: ``(L, C, K)``."""
        half = self.box_size_m / 2  # (K, 3)
        # Box-frame coordinates: R^T v, i.e. v @ R.
        origin = np.einsum("cj,kji->cki", cameras, frames) - np.einsum(
            "kj,kji->ki", self.box_centre_m, frames
        )  # (C, K, 3)
        d = np.einsum("lcj,kji->lcki", direction, frames)  # (L, C, K, 3)
        parallel = d == 0.0
        inside = np.abs(origin) <= half  # (C, K, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - origin) / d
            t2 = (half - origin) / d
        lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        s_in = lo.max(axis=-1)
        s_out = hi.min(axis=-1)
        return np.asarray((s_in <= s_out) & (s_in < 1.0) & (s_out > 0.0))


def _polygons_hit(
    cameras: FloatArray,
    direction: FloatArray,
    origin: FloatArray,
    normal: FloatArray,
    axes: FloatArray,
    start: FloatArray,
    end: FloatArray,
) -> BoolArray:
    """Plane crossing strictly inside the segment, then even-odd point in polygon: ``(L, C, P)``."""
    denominator = direction @ normal.T  # (L, C, P)
    # n.(o - c) per camera and polygon: (C, P).
    numerator = np.einsum("pj,pj->p", origin, normal)[None, :] - cameras @ normal.T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = numerator / denominator
    crosses = (s > 0.0) & (s < 1.0)  # False for NaN and +-inf (parallel)
    s = np.where(crosses, s, 0.0)
    # Crossing point relative to the polygon origin, in its plane's axes: (L, C, P, 2).
    relative = cameras[:, None, :] - origin  # (C, P, 3)
    u = np.einsum("cpj,pij->cpi", relative, axes)[None] + s[..., None] * np.einsum(
        "lcj,pij->lcpi", direction, axes
    )
    x, y = u[..., 0, None], u[..., 1, None]  # (L, C, P, 1)
    ax, ay, bx, by = start[..., 0], start[..., 1], end[..., 0], end[..., 1]  # (P, Vmax)
    straddles = (ay > y) != (by > y)  # False on NaN padding
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
    parity = np.count_nonzero(straddles & (x < x_cross), axis=-1) % 2 == 1
    return np.asarray(crosses & parity)


def facing_away(
    points_m: FloatArray,
    normals: FloatArray,
    cameras_m: FloatArray,
    half_angle_deg: float,
) -> BoolArray:
    """Marker self-occlusion: ``(..., M, C)`` True where camera c is behind marker m's surface.

    points_m, normals ``(..., M, 3)`` (normals need not be unit; NaN or zero: omnidirectional),
    cameras_m ``(C, 3)``: ``degrees(arccos(n.(c - p) / (|n| |c - p|))) > half_angle_deg``. A
    camera exactly at the point has no direction: not facing away.
    """
    points = np.asarray(points_m, dtype=float)
    normal = np.asarray(normals, dtype=float)
    cameras = np.asarray(cameras_m, dtype=float).reshape(-1, 3)
    to_camera = cameras - points[..., None, :]  # (..., M, C, 3)
    dot = np.einsum("...cj,...j->...c", to_camera, normal)
    norms = np.linalg.norm(to_camera, axis=-1) * np.linalg.norm(normal, axis=-1)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cosine = dot / norms
    angle_deg = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    return np.asarray(angle_deg > half_angle_deg)  # NaN -> False


class SingleCameraStats(NamedTuple):
    """How much of a capture only one camera sees (``single_camera_fraction``)."""

    fraction: float
    """Marker-frames seen by exactly one camera / all T x M marker-frames."""
    longest_run_frames: IntArray
    """``(M,)``: per marker, the longest run of consecutive frames seen by exactly one camera."""


def single_camera_fraction(visible: BoolArray) -> SingleCameraStats:
    """Fraction of marker-frames seen by exactly one camera, and the longest such run per marker.

    visible ``(T, M, C)`` bool. With T x M = 0 the fraction is 0.
    """
    mask = np.asarray(visible, dtype=bool)
    if mask.ndim != 3:
        raise ValueError(f"visible must be (T, M, C), got shape {mask.shape}")
    single = np.count_nonzero(mask, axis=-1) == 1  # (T, M)
    frames, markers = single.shape
    fraction = float(single.mean()) if single.size else 0.0
    # Run lengths: pad with False at both ends; runs start at +1 and end at -1 of the diff.
    padded = np.zeros((frames + 2, markers), dtype=np.int8)
    padded[1:-1] = single
    step = np.diff(padded, axis=0)
    longest = np.zeros(markers, dtype=np.int64)
    for m in range(markers):
        starts = np.flatnonzero(step[:, m] == 1)
        ends = np.flatnonzero(step[:, m] == -1)
        if len(starts):
            longest[m] = int(np.max(ends - starts))
    return SingleCameraStats(fraction, longest)
