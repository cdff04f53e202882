"""Plane geometry of the capture: bearings, angle wrapping, segment crossing, fields of view.

All functions broadcast over leading axes; points are ``(..., 2)`` arrays in metres.
``occluded`` is the one occlusion interface the simulation calls (whatever the occluders).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def wrap_angle(angle_rad: FloatArray | float) -> FloatArray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    # mod maps +pi to -pi; the interval is closed at +pi.
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def bearings(points_m: FloatArray, cameras_m: FloatArray) -> FloatArray:
    """Bearing angle of each point seen from each camera, in (-pi, pi].

    points_m: ``(..., M, 2)``; cameras_m: ``(C, 2)``. Returns ``(..., M, C)``, C-ordered
    whatever the points' strides (sums over its axes then round the same way every time).
    A point exactly on a camera has no bearing: NaN.
    """
    dx = points_m[..., 0, None] - cameras_m[:, 0]
    dy = points_m[..., 1, None] - cameras_m[:, 1]
    return np.where((dx == 0.0) & (dy == 0.0), np.nan, np.arctan2(dy, dx))


def _orientation(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Sign of the cross product (b - a) x (c - a): +1 left turn, -1 right turn, 0 collinear."""
    cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )
    return np.sign(cross)


def _within_box(a: FloatArray, b: FloatArray, p: FloatArray) -> BoolArray:
    """Whether p lies in the axis-aligned box spanned by a and b (used for collinear p)."""
    return (
        (np.minimum(a[..., 0], b[..., 0]) <= p[..., 0])
        & (p[..., 0] <= np.maximum(a[..., 0], b[..., 0]))
        & (np.minimum(a[..., 1], b[..., 1]) <= p[..., 1])
        & (p[..., 1] <= np.maximum(a[..., 1], b[..., 1]))
    )


def segments_intersect(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> BoolArray:
    """Whether closed segments [p1, p2] and [q1, q2] share at least one point.

    Touching (an endpoint on the other segment) and collinear overlap count as crossing;
    parallel disjoint segments do not. Arguments broadcast; each is ``(..., 2)``.
    """
    o1 = _orientation(p1, p2, q1)
    o2 = _orientation(p1, p2, q2)
    o3 = _orientation(q1, q2, p1)
    o4 = _orientation(q1, q2, p2)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    touching = (
        ((o1 == 0) & _within_box(p1, p2, q1))
        | ((o2 == 0) & _within_box(p1, p2, q2))
        | ((o3 == 0) & _within_box(q1, q2, p1))
        | ((o4 == 0) & _within_box(q1, q2, p2))
    )
    return np.asarray(proper | touching)


def occluded_by_obstacles(
    points_m: FloatArray, cameras_m: FloatArray, obstacles_m: FloatArray
) -> BoolArray:
    """Whether the sight line camera -> point crosses any obstacle segment.

    points_m: ``(T, M, 2)``; cameras_m: ``(C, 2)``; obstacles_m: ``(K, 2, 2)`` segment end points.
    Returns ``(T, M, C)``. Vectorised over T, M, C; loops over the (few) obstacles only.
    """
    shape = (*points_m.shape[:-1], cameras_m.shape[0])
    occluded = np.zeros(shape, dtype=bool)
    pts = points_m[..., :, None, :]
    for start, end in obstacles_m:
        occluded |= segments_intersect(pts, cameras_m, start, end)
    return occluded


def occluded(points_m: FloatArray, cameras_m: FloatArray, occluders_m: FloatArray) -> BoolArray:
    """Whether the sight line camera -> point is cut by an occluder: ``(..., M, C)``.

    The one occlusion interface of the simulation: points ``(..., M, D)``, camera positions
    ``(C, D)``, occluders as the scene's dimension has them (in the plane: segments
    ``(K, 2, 2)``, their end points). Only planar segments exist today; the 3D occluders (boxes,
    polygons) are added here, by the shape of ``occluders_m``, without touching the callers.
    """
    if points_m.shape[-1] != 2 or occluders_m.shape[1:] != (2, 2):
        raise ValueError(
            f"occluders {occluders_m.shape} for points of dimension {points_m.shape[-1]}: only "
            "planar segments (K, 2, 2) are implemented"
        )
    return occluded_by_obstacles(points_m, cameras_m, occluders_m)


def in_field_of_view(
    bearings_rad: FloatArray, heading_rad: FloatArray, fov_rad: FloatArray
) -> BoolArray:
    """Whether bearings lie within +-fov/2 of each camera's heading, wrapping across +-pi.

    bearings_rad: ``(..., C)``; heading_rad, fov_rad: ``(C,)`` (a fov of 2 pi or more sees all).
    """
    offset = np.abs(wrap_angle(bearings_rad - heading_rad))
    return (offset <= fov_rad / 2.0) | (fov_rad >= 2.0 * np.pi)


def crossing_angle_rad(
    points_m: FloatArray, camera_a_m: FloatArray, camera_b_m: FloatArray
) -> FloatArray:
    """Angle in [0, pi/2] at which the lines of sight camera a -> point and camera b -> point
    cross at the point (lines, not rays: opposite directions cross at 0, like equal ones).

    Arguments broadcast, each ``(..., 2)``. NaN where the point is on either camera (no line).
    """
    u = np.asarray(points_m, dtype=float) - camera_a_m
    v = np.asarray(points_m, dtype=float) - camera_b_m
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    dot = u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1]
    angle = np.arctan2(np.abs(cross), np.abs(dot))
    on_camera = (u == 0.0).all(axis=-1) | (v == 0.0).all(axis=-1)
    return np.asarray(np.where(on_camera, np.nan, angle))
