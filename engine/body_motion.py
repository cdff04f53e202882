"""True marker trajectories: a rigid body's layout moved along a motion generator.

Every generator returns the body centre ``(T, 2)`` and rotation ``(T,)`` at ``t_s = k *
frame_period_s``; ``marker_truth`` places the markers. An explicit motion is the truth itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.interpolate import CubicSpline

from engine.geometry import FloatArray
from engine.spec import (
    CircleMotion,
    CubeBody,
    ExplicitMotion,
    LineMotion,
    MarkersBody,
    RandomWalkMotion,
    ReferenceMotion,
    WaypointsMotion,
)

Pose = tuple[FloatArray, FloatArray]


def body_offsets(body: CubeBody | MarkersBody) -> FloatArray:
    """Marker offsets ``(M, 2)`` in the body frame.

    The cube's vertices (+-h, +-h, +-h), h = edge / 2, ordered M1..M8 as (-,-,-), (+,-,-),
    (+,+,-), (-,+,-), (-,-,+), (+,-,+), (+,+,+), (-,+,+), are drawn on the plane by
    (x, y, z) -> (x + s z cos a, y + s z sin a) (oblique projection, s = 0.5, a = 30 deg).
    """
    if isinstance(body, MarkersBody):
        return np.asarray(body.offsets_m, dtype=float)
    h = body.edge_m / 2
    signs = np.array(
        [
            (-1, -1, -1),
            (1, -1, -1),
            (1, 1, -1),
            (-1, 1, -1),
            (-1, -1, 1),
            (1, -1, 1),
            (1, 1, 1),
            (-1, 1, 1),
        ],
        dtype=float,
    )
    xyz = h * signs
    s, a = body.projection_scale, body.projection_angle_rad
    return np.stack(
        [xyz[:, 0] + s * xyz[:, 2] * math.cos(a), xyz[:, 1] + s * xyz[:, 2] * math.sin(a)], axis=1
    )


def _reference(motion: ReferenceMotion, t_s: FloatArray) -> Pose:
    centre = np.stack([-10.0 + 20.0 * t_s, 1.5 * np.sin(2 * np.pi * t_s)], axis=1)
    return centre, (np.pi / 2) * t_s


def _rotation(motion: LineMotion | CircleMotion | WaypointsMotion, t_s: FloatArray) -> FloatArray:
    return motion.rotation_rad + motion.rotation_rate_rad_s * t_s


def _line(motion: LineMotion, t_s: FloatArray) -> Pose:
    u = t_s / t_s[-1]
    start, end = np.asarray(motion.start_m), np.asarray(motion.end_m)
    return start + u[:, None] * (end - start), _rotation(motion, t_s)


def _circle(motion: CircleMotion, t_s: FloatArray) -> Pose:
    angle = motion.start_angle_rad + 2 * np.pi * motion.revolutions * t_s / t_s[-1]
    centre = np.asarray(motion.centre_m) + motion.radius_m * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1
    )
    return centre, _rotation(motion, t_s)


def _waypoints(motion: WaypointsMotion, t_s: FloatArray) -> Pose:
    points = np.asarray(motion.points_m, dtype=float)
    knots = np.linspace(0.0, t_s[-1], len(points))
    spline = CubicSpline(knots, points, axis=0, bc_type="natural")
    return spline(t_s), _rotation(motion, t_s)


POSE_GENERATORS: dict[str, Callable[..., Pose]] = {
    "reference": _reference,
    "line": _line,
    "circle": _circle,
    "waypoints": _waypoints,
}


def random_walk_truth(
    offsets_m: FloatArray, motion: RandomWalkMotion, frames: int
) -> FloatArray:
    """x_0 = start + offset_m, x_k = x_{k-1} + step_std_m w_k for every marker: ``(T, M, 2)``.

    Drawn from ``numpy.random.default_rng(motion.seed)``: the same motion spec gives the same
    walk.
    """
    rng = np.random.default_rng(np.random.SeedSequence(motion.seed))
    steps = motion.step_std_m * rng.standard_normal((frames - 1, *offsets_m.shape))
    start = np.asarray(motion.start_m) + offsets_m
    walk = np.concatenate([np.zeros((1, *offsets_m.shape)), np.cumsum(steps, axis=0)])
    return np.asarray(start + walk)


def marker_truth(
    body: CubeBody | MarkersBody | None,
    motion: ReferenceMotion
    | LineMotion
    | CircleMotion
    | WaypointsMotion
    | ExplicitMotion
    | RandomWalkMotion,
    frames: int,
    frame_period_s: float,
) -> FloatArray:
    """True marker positions ``(T, M, 2)`` in metres (NaN where an explicit truth has none).

    Marker m at frame k: centre_k + R(theta_k) offset_m, R the rotation by theta_k.
    """
    if isinstance(motion, ExplicitMotion):
        return np.array(motion.positions_m, dtype=float)
    if body is None:
        raise ValueError("a generated motion needs a body")
    if isinstance(motion, RandomWalkMotion):
        return random_walk_truth(body_offsets(body), motion, frames)
    t_s = np.arange(frames) * frame_period_s
    centre, theta = POSE_GENERATORS[motion.kind](motion, t_s)
    offsets = body_offsets(body)
    cos, sin = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x = centre[:, None, 0] + cos * offsets[:, 0] - sin * offsets[:, 1]
    y = centre[:, None, 1] + sin * offsets[:, 0] + cos * offsets[:, 1]
    return np.stack([x, y], axis=-1)
