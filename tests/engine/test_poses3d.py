"""3D poses: layouts, orientation motions, paths, markers (engine/poses3d.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.geometry import FloatArray
from engine.poses3d import (
    box_corners,
    circle_path,
    constant_angular_velocity,
    cube_vertices,
    figure_eight_loop_length_m,
    figure_eight_path,
    figure_eight_period_for_speed,
    heading_orientations,
    line_path,
    marker_normals,
    marker_positions,
    random_walk_3d,
    slerp_orientations,
    spline_path,
)

DT = 0.01
T_S: FloatArray = np.asarray(np.arange(400) * DT, dtype=np.float64)  # 100 Hz, 4 s


def _close(actual: object, desired: object, rtol: float = 1e-7, atol: float = 0.0) -> None:
    """assert_allclose with the desired value broadcast to the actual's shape."""
    got = np.asarray(actual, dtype=float)
    want = np.broadcast_to(np.asarray(desired, dtype=float), got.shape)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol)


def _rates(rotations: Rotation, dt: float) -> np.ndarray:
    """World angular velocity vectors from consecutive rotations: log(R_{k+1} R_k^-1) / dt."""
    return (rotations[1:] * rotations[:-1].inv()).as_rotvec() / dt


def test_cube_and_box_layouts() -> None:
    offsets, normals = cube_vertices(2.1)
    assert offsets.shape == normals.shape == (8, 3)
    _close(np.abs(offsets), 1.05)
    _close(offsets.mean(axis=0), 0.0, atol=1e-15)
    _close(np.linalg.norm(normals, axis=1), 1.0)
    # Outward: along the centre -> vertex direction, and pointing out of every face the
    # vertex is on (positive dot with each of the three face normals).
    assert np.all((normals * offsets).sum(axis=1) > 0)
    assert np.all(np.sign(normals) == np.sign(offsets))
    _close(np.abs(normals), 1 / np.sqrt(3))
    # The planar cube's vertex order M1..M8.
    np.testing.assert_array_equal(
        np.sign(offsets[[0, 1, 6]]), [[-1, -1, -1], [1, -1, -1], [1, 1, 1]]
    )
    offsets, normals = box_corners((0.40, 0.30, 0.20))
    _close(np.ptp(offsets, axis=0), [0.40, 0.30, 0.20])
    _close(normals, offsets / np.linalg.norm(offsets, axis=1)[:, None])
    with pytest.raises(ValueError):
        box_corners((1.0, 0.0, 1.0))


def test_constant_angular_velocity() -> None:
    axis = np.array([1.0, 2.0, -0.5])
    initial = Rotation.from_rotvec([0.2, -0.1, 0.4])
    rotations = constant_angular_velocity(axis, 1.7, T_S, initial)
    assert len(rotations) == len(T_S)
    matrices = rotations.as_matrix()
    _close(
        matrices @ matrices.transpose(0, 2, 1),
        np.broadcast_to(np.eye(3), matrices.shape),
        atol=1e-12,
    )
    _close(np.linalg.det(matrices), 1.0)
    # Finite-difference angular velocity = rate x unit axis, every frame.
    rates = _rates(rotations, DT)
    _close(rates, 1.7 * axis / np.linalg.norm(axis), rtol=1e-9, atol=1e-9)
    _close(rotations[0].as_matrix(), initial.as_matrix(), atol=1e-15)
    with pytest.raises(ValueError):
        constant_angular_velocity((0, 0, 0), 1.0, T_S)


def test_slerp_hits_keys_clamps_and_turns_uniformly() -> None:
    key_times = np.array([0.5, 1.5, 3.0])
    keys = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.2], [0.8, -0.3, 0.5]])
    rotations = slerp_orientations(key_times, keys, T_S)
    for time, key in zip(key_times, keys, strict=True):
        index = round(time / DT)
        _close(rotations[index].as_matrix(), Rotation.from_rotvec(key).as_matrix(), atol=1e-12)
    # Clamped outside the keys.
    before, after = np.less(T_S, key_times[0]), np.greater(T_S, key_times[-1])
    _close(rotations[before].magnitude(), 0.0, atol=1e-12)
    _close((rotations[after] * Rotation.from_rotvec(keys[-1]).inv()).magnitude(), 0.0, atol=1e-12)
    # Between two keys the rotation turns at a constant rate about a fixed axis.
    inside = (T_S > 0.5) & (T_S < 1.49)
    rates = _rates(rotations[inside], DT)
    _close(rates, np.tile([0, 0, 1.2], (len(rates), 1)), atol=1e-9)
    # Scalar-last quaternions give the same.
    quats = Rotation.from_rotvec(keys).as_quat()
    again = slerp_orientations(key_times, quats, T_S)
    _close(again.as_matrix(), rotations.as_matrix(), atol=1e-12)
    single = slerp_orientations([1.0], keys[1:2], T_S[:5])
    assert len(single) == 5
    with pytest.raises(ValueError):
        slerp_orientations([1.0, 1.0], keys[:2], T_S)


def test_figure_eight_analytic_derivatives_match_numerical() -> None:
    size, speed = (3.0, 1.6), 1.3
    period = figure_eight_period_for_speed(size, speed, bob_amplitude_m=0.05)
    t = np.arange(0, period, 1e-4)
    path = figure_eight_path((0.5, -0.2, 0.9), size, period, t, bob_amplitude_m=0.05)
    # Mean speed over one loop is the asked one (numerical arc length of the sampled path).
    steps = np.linalg.norm(np.diff(path.position_m, axis=0), axis=1)
    closing = np.linalg.norm(path.position_m[0] - path.position_m[-1])
    assert (steps.sum() + closing) / period == pytest.approx(speed, rel=1e-6)
    # Speed and acceleration magnitudes against central differences.
    velocity = np.gradient(path.position_m, t, axis=0)
    acceleration = np.gradient(velocity, t, axis=0)
    interior = slice(2, -2)
    _close(
        np.linalg.norm(velocity, axis=1)[interior],
        np.linalg.norm(path.velocity_m_s, axis=1)[interior],
        rtol=1e-6,
        atol=1e-6,
    )
    _close(
        np.linalg.norm(acceleration, axis=1)[interior],
        np.linalg.norm(path.acceleration_m_s2, axis=1)[interior],
        rtol=1e-4,
        atol=1e-4,
    )
    # It fills the L x W rectangle about the centre, at the centre height +- the bob.
    _close(np.ptp(path.position_m, axis=0), [3.0, 1.6, 0.1], rtol=1e-6)
    _close(path.position_m[0], [0.5, -0.2, 0.9])
    # A degenerate eight (W = 0) is a
    # back-and-forth line of length 2 L.
    assert figure_eight_loop_length_m((3.0, 0.0)) == pytest.approx(6.0, rel=1e-10)


def test_circle_and_line_paths() -> None:
    normal = np.array([0.3, -0.4, 1.0])
    path = circle_path((1.0, 2.0, 0.5), 0.8, 2.5, T_S, plane_normal=normal, phase_rad=0.3)
    rel = path.position_m - [1.0, 2.0, 0.5]
    _close(np.linalg.norm(rel, axis=1), 0.8)
    _close(rel @ normal, 0.0, atol=1e-12)  # in the plane
    _close(np.linalg.norm(path.velocity_m_s, axis=1), 0.8 * 2.5)
    _close(np.linalg.norm(path.acceleration_m_s2, axis=1), 0.8 * 2.5**2)
    _close(np.gradient(path.position_m, T_S, axis=0)[1:-1], path.velocity_m_s[1:-1], atol=2e-3)
    # Default plane: counter-clockwise seen from +z, starting on +x at phase 0.
    flat = circle_path((0, 0, 0), 1.0, 1.0, np.array([0.0, 0.1]))
    _close(flat.position_m[0], [1, 0, 0])
    assert flat.position_m[1, 1] > 0
    line = line_path((0, 0, 1), (4, -2, 1), T_S)
    _close(line.position_m[[0, -1]], [[0, 0, 1], [4, -2, 1]])
    _close(np.diff(line.position_m, axis=0) / DT, line.velocity_m_s[1:])


def test_spline_path_interpolates_and_holds_its_ends() -> None:
    waypoints = np.array([[0, 0, 1], [1, 2, 1.5], [3, 1, 0.8], [4, -1, 1.0]], dtype=float)
    key_times = np.array([0.5, 1.5, 2.5, 3.5])
    path = spline_path(waypoints, key_times, T_S)
    for time, point in zip(key_times, waypoints, strict=True):
        _close(path.position_m[round(time / DT)], point, atol=1e-12)
    _close(path.position_m[T_S < 0.5], waypoints[0])
    _close(path.velocity_m_s[T_S > 3.5], 0.0)
    inner = (T_S > 0.6) & (T_S < 3.4)
    numerical = np.gradient(path.position_m, T_S, axis=0)
    _close(numerical[inner], path.velocity_m_s[inner], atol=1e-3)


def test_markers_are_rigid_and_normals_turn_with_the_body() -> None:
    offsets, normals = box_corners((0.40, 0.30, 0.20))
    path = figure_eight_path((0, 0, 0.9), (3.0, 1.6), 6.0, T_S, bob_amplitude_m=0.05)
    tilt = Rotation.from_euler("x", 0.3)
    rotations = heading_orientations(path.velocity_m_s, tilt) * constant_angular_velocity(
        (0, 1, 0), 0.4, T_S
    )
    markers = marker_positions(path.position_m, rotations, offsets)
    assert markers.shape == (len(T_S), 8, 3)
    pairwise = np.linalg.norm(markers[:, :, None] - markers[:, None], axis=-1)
    body = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    _close(pairwise, np.broadcast_to(body, pairwise.shape), atol=1e-12)
    _close(markers.mean(axis=1), path.position_m, atol=1e-12)
    world_normals = marker_normals(rotations, normals)
    # Still outward: along centre -> marker, unit.
    radial = markers - path.position_m[:, None]
    _close(world_normals, radial / np.linalg.norm(radial, axis=-1, keepdims=True), atol=1e-12)
    nan_normals = normals.copy()
    nan_normals[2] = np.nan
    assert np.isnan(marker_normals(rotations, nan_normals)[:, 2]).all()


def test_heading_follows_the_velocity() -> None:
    velocity = np.array([[0, 0, 0], [1.0, 1.0, 0.3], [0, 0, 0], [-1.0, 0.0, 0], [-1.0, -0.01, 0]])
    rotations = heading_orientations(velocity)
    x_axis = rotations.apply([1.0, 0, 0])
    _close(x_axis[1], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-12)
    _close(x_axis[0], x_axis[1], atol=1e-12)  # before motion: first heading
    _close(x_axis[2], x_axis[1], atol=1e-12)  # stopped: holds
    _close(x_axis[3], [-1, 0, 0], atol=1e-12)
    yaw = rotations.as_euler("zyx")[:, 0]
    assert np.all(np.abs(np.diff(np.unwrap(yaw))) < np.pi)


def test_random_walk_3d() -> None:
    start = np.array([[0.0, 0, 1], [1, 1, 1]])
    walk = random_walk_3d(start, 0.01, 2000, np.random.default_rng(3))
    assert walk.shape == (2000, 2, 3)
    np.testing.assert_array_equal(walk[0], start)
    steps = np.diff(walk, axis=0)
    assert steps.std() == pytest.approx(0.01, rel=0.03)
    again = random_walk_3d(start, 0.01, 2000, np.random.default_rng(3))
    np.testing.assert_array_equal(walk, again)
    # Same draws as the planar walk's order: one (T - 1, M, 3) standard normal block.
    draws = np.random.default_rng(3).standard_normal((1999, 2, 3))
    _close(steps, 0.01 * draws, atol=1e-15)
