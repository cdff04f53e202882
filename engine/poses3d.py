"""3D poses of a rigid body over time: marker layouts, orientation motions, position paths.

Pure functions of arrays and floats (the spec is wired to them in ``engine/body_motion.py``).
A pose at time t is a position ``x(t)`` (the body centre, ``(3,)`` metres) and an orientation
``R(t)``, a ``scipy.spatial.transform.Rotation`` (body-to-world: ``world = x + R body``).
Orientations are unit quaternions held by scipy; where a quaternion is given or returned it is
**scalar-last**, ``(x, y, z, w)``, scipy's convention (``Rotation.from_quat`` /
``as_quat``). No quaternion arithmetic is written here: composition, slerp and rotation of
vectors are scipy's (``Rotation``, ``Slerp``).

Paths return a ``Path3D`` (position ``(T, 3)``, velocity ``(T, 3)``, acceleration ``(T, 3)``,
analytic, not finite differences) at the times ``t_s (T,)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from engine.geometry import FloatArray

# The cube's vertex order, as the planar cube body (engine/body_motion.py): M1..M8.
_CUBE_SIGNS = np.array(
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


class Path3D(NamedTuple):
    """A position path sampled at ``t_s (T,)``: each field ``(T, 3)``."""

    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray


# --- marker layouts --------------------------------------------------------------------------


def box_corners(size_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The 8 corners of a box of full edge lengths ``size_m (3,)`` centred at 0.

    Returns offsets ``(8, 3)`` = ``(+-sx/2, +-sy/2, +-sz/2)`` in the cube order M1..M8
    ((-,-,-), (+,-,-), (+,+,-), (-,+,-), (-,-,+), (+,-,+), (+,+,+), (-,+,+)), and outward unit
    normals ``(8, 3)`` pointing from the centre through each corner (``offset / |offset|``;
    for a cube, the vertex normal of its three faces). The lab cluster is
    ``box_corners((0.40, 0.30, 0.20))``.
    """
    size = np.asarray(size_m, dtype=float).reshape(3)
    if np.any(size <= 0):
        raise ValueError(f"box sizes must be > 0, got {size.tolist()}")
    offsets = _CUBE_SIGNS * size / 2
    normals = offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
    return offsets, normals


def cube_vertices(edge_m: float) -> tuple[FloatArray, FloatArray]:
    """The cube's 8 vertices ``(8, 3)`` (edge ``edge_m``, centred at 0, order M1..M8) and their
    outward unit normals ``(8, 3)`` (``(+-1, +-1, +-1) / sqrt(3)``)."""
    return box_corners((edge_m, edge_m, edge_m))


# --- orientation motions ---------------------------------------------------------------------


def constant_angular_velocity(
    axis: ArrayLike,
    rate_rad_s: float,
    t_s: FloatArray,
    initial: Rotation | None = None,
) -> Rotation:
    """Rotation about a fixed world axis at a constant rate: ``(T)`` rotations.

    ``R(t) = exp(rate t [a]x) R0``, ``a = axis / |axis|`` (world frame: the angular velocity
    ``omega = rate a`` is constant in the world), ``R0 = initial`` (identity by default).
    """
    a = np.asarray(axis, dtype=float).reshape(3)
    norm = float(np.linalg.norm(a))
    if norm == 0.0:
        raise ValueError("the rotation axis must not be zero")
    t = np.asarray(t_s, dtype=float).reshape(-1)
    spin = Rotation.from_rotvec((rate_rad_s / norm) * t[:, None] * a)
    start = Rotation.identity() if initial is None else initial
    return spin * start


def _as_rotations(keys: Rotation | ArrayLike) -> Rotation:
    """Key orientations: a Rotation, ``(K, 3)`` rotation vectors (rad) or ``(K, 4)`` scalar-last
    quaternions (normalised by scipy)."""
    if isinstance(keys, Rotation):
        return keys
    array = np.asarray(keys, dtype=float)
    if array.ndim == 2 and array.shape[1] == 3:
        return Rotation.from_rotvec(array)
    if array.ndim == 2 and array.shape[1] == 4:
        return Rotation.from_quat(array)  # scalar-last (x, y, z, w)
    raise ValueError(
        f"key orientations must be (K, 3) rotvecs or (K, 4) quaternions, got {array.shape}"
    )


def slerp_orientations(
    key_times_s: ArrayLike, keys: Rotation | ArrayLike, t_s: FloatArray
) -> Rotation:
    """Spherical linear interpolation between key orientations: ``(T)`` rotations.

    key_times_s ``(K,)`` strictly increasing; keys ``(K, 3)`` rotation vectors (rad), ``(K, 4)``
    scalar-last quaternions ``(x, y, z, w)`` or a Rotation of K. Times outside the keys are
    clamped (the first / last key holds). A single key is a constant orientation.
    """
    times = np.asarray(key_times_s, dtype=float).reshape(-1)
    rotations = _as_rotations(keys)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    if len(rotations) != len(times) or len(times) == 0:
        raise ValueError("one key time per key orientation, at least one")
    if np.any(np.diff(times) <= 0):
        raise ValueError("key times must be strictly increasing")
    if len(times) == 1:
        return Rotation.concatenate([rotations] * len(t)) if len(t) else rotations[:0]
    return Slerp(times, rotations)(np.clip(t, times[0], times[-1]))


def heading_orientations(
    velocity_m_s: FloatArray, tilt: Rotation | None = None, yaw_offset_rad: float = 0.0
) -> Rotation:
    """Yaw that follows the horizontal heading of a path, then an optional body tilt: ``(T)``.

    ``R(t) = Rz(atan2(vy, vx) + yaw_offset) * tilt``: the body's x axis points along the
    horizontal velocity (the tilt, a body-frame rotation, is applied first). The heading is
    unwrapped over time so the yaw is continuous; where the horizontal speed is 0 the previous
    heading holds (0 before any motion).
    """
    v = np.asarray(velocity_m_s, dtype=float).reshape(-1, 3)
    moving = np.hypot(v[:, 0], v[:, 1]) > 0
    heading = np.arctan2(v[:, 1], v[:, 0])
    if not moving.any():
        heading = np.zeros(len(v))
    else:
        index = np.where(moving, np.arange(len(v)), 0)
        index = np.maximum.accumulate(index)
        first = int(np.argmax(moving))
        index[:first] = first
        heading = np.unwrap(heading[index])
    yaw = Rotation.from_rotvec((heading + yaw_offset_rad)[:, None] * np.array([0.0, 0.0, 1.0]))
    return yaw if tilt is None else yaw * tilt


# --- position paths --------------------------------------------------------------------------


def line_path(start_m: ArrayLike, end_m: ArrayLike, t_s: FloatArray) -> Path3D:
    """Uniform motion from ``start_m`` at ``t_s[0]`` to ``end_m`` at ``t_s[-1]``.

    ``x(t) = start + (t - t0) / (t_end - t0) (end - start)`` (the planar line motion's rule);
    a single frame stays at start.
    """
    start = np.asarray(start_m, dtype=float).reshape(3)
    end = np.asarray(end_m, dtype=float).reshape(3)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    duration = float(t[-1] - t[0]) if len(t) else 0.0
    if duration <= 0:
        zeros = np.zeros((len(t), 3))
        return Path3D(np.broadcast_to(start, (len(t), 3)).copy(), zeros, zeros.copy())
    velocity = (end - start) / duration
    position = start + (t - t[0])[:, None] * velocity
    return Path3D(position, np.broadcast_to(velocity, (len(t), 3)).copy(), np.zeros((len(t), 3)))


def _plane_axes(normal: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Orthonormal ``u, v, n`` with ``n`` the unit normal and ``u x v = n``; for ``n = z``,
    ``u = x`` and ``v = y`` (then x, then y, as the helper axis otherwise)."""
    n = np.asarray(normal, dtype=float).reshape(3)
    norm = float(np.linalg.norm(n))
    if norm == 0.0:
        raise ValueError("the plane normal must not be zero")
    n = n / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = helper - (helper @ n) * n
    u /= np.linalg.norm(u)
    return u, np.cross(n, u), n


def circle_path(
    centre_m: ArrayLike,
    radius_m: float,
    angular_rate_rad_s: float,
    t_s: FloatArray,
    plane_normal: ArrayLike = (0.0, 0.0, 1.0),
    phase_rad: float = 0.0,
) -> Path3D:
    """Uniform circular motion in the plane through ``centre_m`` normal to ``plane_normal``.

    ``x(t) = c + r (cos phi u + sin phi v)``, ``phi = phase + rate t``, with ``u, v`` the
    plane's axes (``u = x``, ``v = y`` for the default horizontal plane: counter-clockwise
    seen from +z for a positive rate). Speed ``r |rate|``, centripetal acceleration
    ``r rate^2``.
    """
    centre = np.asarray(centre_m, dtype=float).reshape(3)
    u, v, _ = _plane_axes(plane_normal)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    phi = phase_rad + angular_rate_rad_s * t
    cos, sin = np.cos(phi)[:, None], np.sin(phi)[:, None]
    w = angular_rate_rad_s
    position = centre + radius_m * (cos * u + sin * v)
    velocity = radius_m * w * (-sin * u + cos * v)
    acceleration = -radius_m * w**2 * (cos * u + sin * v)
    return Path3D(position, velocity, acceleration)


def figure_eight_path(
    centre_m: ArrayLike,
    size_m: ArrayLike,
    period_s: float,
    t_s: FloatArray,
    bob_amplitude_m: float = 0.0,
    bobs_per_loop: int = 2,
    phase_rad: float = 0.0,
) -> Path3D:
    """A horizontal figure-eight (lemniscate of Gerono) with an optional vertical bob.

    ``size_m = (L, W)``: the figure fills an L x W rectangle (x by y) about ``centre_m`` (whose
    z is the height). With ``theta = 2 pi t / period + phase``:
    ``x = cx + (L/2) sin theta``, ``y = cy + (W/2) sin 2 theta``,
    ``z = cz + bob_amplitude sin(bobs_per_loop theta)``. One loop per period, crossing the
    centre twice; velocity and acceleration are the analytic derivatives.
    ``figure_eight_period_for_speed`` gives the period for a mean speed.
    """
    centre = np.asarray(centre_m, dtype=float).reshape(3)
    length, width = np.asarray(size_m, dtype=float).reshape(2)
    if period_s <= 0:
        raise ValueError(f"period_s must be > 0, got {period_s}")
    w = 2 * math.pi / period_s
    theta = w * np.asarray(t_s, dtype=float).reshape(-1) + phase_rad
    a, b, h, k = length / 2, width / 2, bob_amplitude_m, float(bobs_per_loop)
    position = centre + np.stack(
        [a * np.sin(theta), b * np.sin(2 * theta), h * np.sin(k * theta)], axis=1
    )
    velocity = w * np.stack(
        [a * np.cos(theta), 2 * b * np.cos(2 * theta), h * k * np.cos(k * theta)], axis=1
    )
    acceleration = -(w**2) * np.stack(
        [a * np.sin(theta), 4 * b * np.sin(2 * theta), h * k**2 * np.sin(k * theta)], axis=1
    )
    return Path3D(position, velocity, acceleration)


def figure_eight_loop_length_m(
    size_m: ArrayLike, bob_amplitude_m: float = 0.0, bobs_per_loop: int = 2
) -> float:
    """Arc length of one loop of ``figure_eight_path`` (numerical quadrature of
    ``|dx/dtheta|`` over ``theta`` in [0, 2 pi])."""
    length, width = np.asarray(size_m, dtype=float).reshape(2)
    a, b, h, k = length / 2, width / 2, bob_amplitude_m, float(bobs_per_loop)

    def speed(theta: float) -> float:
        return math.sqrt(
            (a * math.cos(theta)) ** 2
            + (2 * b * math.cos(2 * theta)) ** 2
            + (h * k * math.cos(k * theta)) ** 2
        )

    total = 0.0
    # Quarter loops: the integrand's kinks (where it is small) sit on their ends.
    for lo in np.linspace(0.0, 2 * math.pi, 9)[:-1]:
        total += quad(speed, lo, lo + math.pi / 4, epsabs=1e-12, epsrel=1e-12, limit=200)[0]
    return total


def figure_eight_period_for_speed(
    size_m: ArrayLike, speed_m_s: float, bob_amplitude_m: float = 0.0, bobs_per_loop: int = 2
) -> float:
    """Period (s) of ``figure_eight_path`` whose mean speed (loop length / period) is
    ``speed_m_s``."""
    if speed_m_s <= 0:
        raise ValueError(f"speed_m_s must be > 0, got {speed_m_s}")
    return figure_eight_loop_length_m(size_m, bob_amplitude_m, bobs_per_loop) / speed_m_s


def spline_path(
    waypoints_m: ArrayLike,
    key_times_s: ArrayLike,
    t_s: FloatArray,
    bc_type: str = "natural",
) -> Path3D:
    """Cubic spline through ``waypoints_m (W, 3)`` at ``key_times_s (W,)`` (W >= 2, strictly
    increasing): ``scipy.interpolate.CubicSpline`` (natural end conditions by default, as the
    planar waypoints motion). Outside the key times the path holds its end waypoint (velocity
    and acceleration 0).
    """
    points = np.asarray(waypoints_m, dtype=float)
    times = np.asarray(key_times_s, dtype=float).reshape(-1)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2 or len(times) != len(points):
        raise ValueError("spline_path needs (W >= 2, 3) waypoints and W key times")
    spline = CubicSpline(times, points, axis=0, bc_type=bc_type)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    inside = ((t >= times[0]) & (t <= times[-1]))[:, None]
    clamped = np.clip(t, times[0], times[-1])
    return Path3D(
        spline(clamped),
        np.where(inside, spline(clamped, 1), 0.0),
        np.where(inside, spline(clamped, 2), 0.0),
    )


# --- markers ---------------------------------------------------------------------------------


def marker_positions(
    centres_m: FloatArray, rotations: Rotation, offsets_m: FloatArray
) -> FloatArray:
    """``x_tm = c_t + R_t o_m``: markers ``(T, M, 3)`` from centres ``(T, 3)``, T rotations and
    body-frame offsets ``(M, 3)``."""
    centres = np.asarray(centres_m, dtype=float).reshape(-1, 3)
    matrices = rotations.as_matrix().reshape(-1, 3, 3)
    if len(matrices) != len(centres):
        raise ValueError(f"{len(centres)} centres but {len(matrices)} rotations")
    rotated = np.einsum("tij,mj->tmi", matrices, np.asarray(offsets_m, dtype=float))
    return np.asarray(centres[:, None, :] + rotated)


def marker_normals(rotations: Rotation, normals: FloatArray) -> FloatArray:
    """``n_tm = R_t n_m``: body-frame normals ``(M, 3)`` in the world, ``(T, M, 3)`` (a NaN
    normal stays NaN)."""
    matrices = rotations.as_matrix().reshape(-1, 3, 3)
    return np.asarray(np.einsum("tij,mj->tmi", matrices, np.asarray(normals, dtype=float)))


def random_walk_3d(
    start_m: FloatArray, step_std_m: float, frames: int, rng: np.random.Generator
) -> FloatArray:
    """Independent Gaussian random walk per marker: ``(T, M, 3)``.

    ``x_0 = start (M, 3)``, ``x_k = x_{k-1} + step_std_m w_k``, ``w_k ~ N(0, I_3)`` drawn in one
    ``rng.standard_normal((T - 1, M, 3))`` (the planar walk's draw order).
    """
    start = np.asarray(start_m, dtype=float).reshape(-1, 3)
    steps = step_std_m * rng.standard_normal((frames - 1, *start.shape))
    walk = np.concatenate([np.zeros((1, *start.shape)), np.cumsum(steps, axis=0)])
    return np.asarray(start + walk)
