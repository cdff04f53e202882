"""True marker trajectories: a rigid body's layout moved along a motion generator.

Planar scenes: every generator returns the body centre ``(T, 2)`` and rotation ``(T,)`` at
``t_s = k * frame_period_s``; ``marker_truth`` places the markers. An explicit motion is the
truth itself.

3D scenes (``dimension=3``): the body's pose is a centre ``(T, 3)`` and an orientation (scipy
``Rotation``, body to world; quaternions scalar-last as scipy's) from ``engine.poses3d``;
marker m at frame k is ``x_k + R_k o_m``, and its outward normal ``R_k n_m``
(``marker_normals_over_time``: the cube's vertex normals, a markers body's ``normals``, or for
an explicit motion the direction from each segment's per-frame centroid). Motions in 3D:
``line`` / ``circle`` (horizontal) / ``waypoints`` (cubic spline through evenly timed points)
with the orientation of ``orientation`` (spin or slerped keys) or else a yaw about z from
``rotation_rad`` + ``rotation_rate_rad_s`` t; ``figure_eight`` (heading along the path, banking
by ``tilt_rad``); ``reference`` at ``height_m``; ``random_walk`` per marker (no rotation).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from engine import poses3d
from engine.geometry import FloatArray
from engine.spec import (
    CircleMotion,
    CubeBody,
    ExplicitMotion,
    FigureEightMotion,
    LineMotion,
    MarkersBody,
    RandomWalkMotion,
    ReferenceMotion,
    WaypointsMotion,
)

Pose = tuple[FloatArray, FloatArray]
Pose3D = tuple[FloatArray, Rotation]
"""Centre ``(T, 3)`` and orientation (T rotations, body to world)."""
Body = CubeBody | MarkersBody
Motion = (
    ReferenceMotion
    | LineMotion
    | CircleMotion
    | WaypointsMotion
    | FigureEightMotion
    | ExplicitMotion
    | RandomWalkMotion
)


def body_offsets(body: CubeBody | MarkersBody) -> FloatArray:
    """Marker offsets ``(M, 2)`` in the body frame.

    The cube's vertices (+-h, +-h, +-h), h = edge / 2, ordered M1..M8 as (-,-,-), (+,-,-),
    (+,+,-), (-,+,-), (-,-,+), (+,-,+), (+,+,+), (-,+,+), are drawn on the plane by
    (x, y, z) -> (x + s z cos a, y + s z sin a) (oblique projection, s = 0.5, a = 30 deg).
    """
    if isinstance(body, MarkersBody):
        return np.asarray(body.offsets_m, dtype=float)
    xyz, _ = poses3d.cube_vertices(body.edge_m)  # the vertices M1..M8 (exactly +-edge/2)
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
    centre = _origin(motion.centre_m, 2) + motion.radius_m * np.stack(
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


def _origin(point: tuple[float, ...] | None, dimension: int) -> FloatArray:
    """A point field of a motion; None (its default) is the origin."""
    return np.zeros(dimension) if point is None else np.asarray(point, dtype=float)


def random_walk_truth(
    offsets_m: FloatArray, motion: RandomWalkMotion, frames: int
) -> FloatArray:
    """x_0 = start + offset_m, x_k = x_{k-1} + step_std_m w_k for every marker: ``(T, M, D)``
    (D the offsets' width; w_k ~ N(0, I_D)).

    Drawn from ``numpy.random.default_rng(motion.seed)``: the same motion spec gives the same
    walk.
    """
    rng = np.random.default_rng(np.random.SeedSequence(motion.seed))
    steps = motion.step_std_m * rng.standard_normal((frames - 1, *offsets_m.shape))
    start = _origin(motion.start_m, offsets_m.shape[-1]) + offsets_m
    walk = np.concatenate([np.zeros((1, *offsets_m.shape)), np.cumsum(steps, axis=0)])
    return np.asarray(start + walk)


def body_offsets_3d(body: Body) -> tuple[FloatArray, FloatArray]:
    """3D layout: offsets ``(M, 3)`` in the body frame and unit outward normals ``(M, 3)``
    (the cube's vertex normals ``(+-1, +-1, +-1) / sqrt 3``; a markers body's ``normals``
    normalised, NaN without them)."""
    if isinstance(body, CubeBody):
        return poses3d.cube_vertices(body.edge_m)
    offsets = np.asarray(body.offsets_m, dtype=float)
    if body.normals is None:
        return offsets, np.full(offsets.shape, np.nan)
    normals = np.asarray(body.normals, dtype=float)
    return offsets, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _orientation_3d(
    motion: LineMotion | CircleMotion | WaypointsMotion, t_s: FloatArray
) -> Rotation:
    spec = motion.orientation
    if spec is None:
        return Rotation.from_euler("z", _rotation(motion, t_s)[:, None])
    if spec.kind == "spin":
        initial = Rotation.from_rotvec(np.asarray(spec.initial_rotvec_rad, dtype=float))
        return poses3d.constant_angular_velocity(spec.axis, spec.rate_rad_s, t_s, initial)
    return poses3d.slerp_orientations(spec.times_s, np.asarray(spec.rotvecs_rad), t_s)


def _figure_eight_3d(motion: FigureEightMotion, t_s: FloatArray) -> Pose3D:
    period = poses3d.figure_eight_period_for_speed(
        motion.size_m, motion.mean_speed_m_s, motion.bob_amplitude_m
    )
    path = poses3d.figure_eight_path(
        motion.centre_m, motion.size_m, period, t_s, motion.bob_amplitude_m,
        phase_rad=motion.start_phase_rad,
    )
    phase = motion.start_phase_rad + 2 * np.pi * t_s / period
    bank = Rotation.from_euler("x", (motion.tilt_rad * np.sin(phase))[:, None])
    if not motion.yaw_follows_path:
        return path.position_m, bank
    return path.position_m, poses3d.heading_orientations(path.velocity_m_s, tilt=bank)


def pose_3d(motion: Motion, t_s: FloatArray) -> Pose3D:
    """The body's centre ``(T, 3)`` and orientation at ``t_s`` for a generated 3D motion."""
    if isinstance(motion, ReferenceMotion):
        centre, theta = _reference(motion, t_s)
        centre = np.column_stack([centre, np.full(len(t_s), motion.height_m)])
        return centre, Rotation.from_euler("z", theta[:, None])
    if isinstance(motion, FigureEightMotion):
        return _figure_eight_3d(motion, t_s)
    if isinstance(motion, LineMotion):
        path = poses3d.line_path(motion.start_m, motion.end_m, t_s)
    elif isinstance(motion, CircleMotion):
        rate = 2 * np.pi * motion.revolutions / t_s[-1]
        path = poses3d.circle_path(
            _origin(motion.centre_m, 3), motion.radius_m, rate, t_s,
            phase_rad=motion.start_angle_rad,
        )
    elif isinstance(motion, WaypointsMotion):
        knots = np.linspace(0.0, t_s[-1], len(motion.points_m))
        path = poses3d.spline_path(motion.points_m, knots, t_s)
    else:
        raise ValueError(f"motion '{motion.kind}' has no body pose")
    return path.position_m, _orientation_3d(motion, t_s)


def _segment_normals(positions_m: FloatArray, segments: list[list[int]]) -> FloatArray:
    """``(T, M, 3)``: each segment member's unit direction away from the centroid of the
    segment's recorded markers in that frame; NaN outside segments, where the marker is not
    recorded, or where it is the centroid."""
    normals = np.full(positions_m.shape, np.nan)
    for group in segments:
        members = np.asarray(group) - 1
        points = positions_m[:, members]
        recorded = ~np.isnan(points[..., 0])
        count = recorded.sum(axis=1)
        total = np.where(recorded[..., None], points, 0.0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            centroid = total / count[:, None]
            away = points - centroid[:, None]
            length = np.linalg.norm(away, axis=-1, keepdims=True)
            normals[:, members] = np.where(length > 0, away / length, np.nan)
    return normals


def marker_normals_over_time(
    body: Body | None, motion: Motion, frames: int, frame_period_s: float
) -> FloatArray | None:
    """3D scenes: each marker's unit outward normal in the world, ``(T, M, 3)`` (NaN = none,
    never facing away), or None when the scene has no self-occlusion
    (``visibility_half_angle_deg`` unset: ``self_occlusion_half_angle_deg``).

    A body's normals turn with it (``R_k n_m``); an explicit motion's point away from each
    segment's per-frame centroid.
    """
    if self_occlusion_half_angle_deg(body, motion) is None:
        return None
    if isinstance(motion, ExplicitMotion):
        assert motion.segments is not None
        return _segment_normals(np.array(motion.positions_m, dtype=float), motion.segments)
    assert body is not None
    _, normals = body_offsets_3d(body)
    if isinstance(motion, RandomWalkMotion):
        return np.broadcast_to(normals, (frames, *normals.shape)).copy()
    _, rotations = pose_3d(motion, _times(frames, frame_period_s))
    return poses3d.marker_normals(rotations, normals)


def self_occlusion_half_angle_deg(body: Body | None, motion: Motion) -> float | None:
    """The half-angle beyond which a marker is hidden from a camera by its own body
    (``visibility_half_angle_deg`` of the body, or of an explicit motion); None = off."""
    if isinstance(motion, ExplicitMotion):
        return motion.visibility_half_angle_deg
    return None if body is None else body.visibility_half_angle_deg


def _times(frames: int, frame_period_s: float) -> FloatArray:
    """``t_s = k * frame_period_s``, k = 0..T-1."""
    return np.asarray(np.arange(frames) * frame_period_s, dtype=float)


def marker_truth(
    body: Body | None,
    motion: Motion,
    frames: int,
    frame_period_s: float,
    dimension: int = 2,
) -> FloatArray:
    """True marker positions ``(T, M, D)`` in metres (NaN where an explicit truth has none).

    Planar: marker m at frame k is centre_k + R(theta_k) offset_m, R the rotation by theta_k.
    3D (``dimension=3``): centre_k + R_k offset_m (``pose_3d``, ``body_offsets_3d``).
    """
    if isinstance(motion, ExplicitMotion):
        return np.array(motion.positions_m, dtype=float)
    if body is None:
        raise ValueError("a generated motion needs a body")
    if dimension == 3:
        offsets, _ = body_offsets_3d(body)
        if isinstance(motion, RandomWalkMotion):
            return random_walk_truth(offsets, motion, frames)
        centre3, rotations = pose_3d(motion, _times(frames, frame_period_s))
        return poses3d.marker_positions(centre3, rotations, offsets)
    if isinstance(motion, FigureEightMotion):
        raise ValueError("a figure_eight motion is 3D")
    if isinstance(motion, RandomWalkMotion):
        return random_walk_truth(body_offsets(body), motion, frames)
    t_s = np.arange(frames) * frame_period_s
    centre, theta = POSE_GENERATORS[motion.kind](motion, t_s)
    offsets = body_offsets(body)
    cos, sin = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x = centre[:, None, 0] + cos * offsets[:, 0] - sin * offsets[:, 1]
    y = centre[:, None, 1] + sin * offsets[:, 0] + cos * offsets[:, 1]
    return np.stack([x, y], axis=-1)
