import math

import numpy as np
import pytest

from engine.geometry import (
    bearings,
    in_field_of_view,
    occluded,
    occluded_by_obstacles,
    segments_intersect,
    wrap_angle,
)


def _cross(p1, p2, q1, q2):
    return bool(segments_intersect(*(np.asarray(p, dtype=float) for p in (p1, p2, q1, q2))))


@pytest.mark.parametrize(
    ("p1", "p2", "q1", "q2", "expected"),
    [
        ((0, 0), (2, 2), (0, 2), (2, 0), True),  # proper crossing
        ((0, 0), (1, 1), (1, 1), (2, 0), True),  # touching end points
        ((0, 0), (2, 0), (1, 0), (1, 5), True),  # T: an end point on the other segment
        ((0, 0), (2, 0), (1, 1e-12), (1, 5), False),  # just above
        ((0, 0), (2, 0), (1, 0), (3, 0), True),  # collinear overlap
        ((0, 0), (1, 0), (2, 0), (3, 0), False),  # collinear, disjoint
        ((0, 0), (2, 0), (0, 1), (2, 1), False),  # parallel
        ((0, 0), (1, 1), (2, 2), (3, 3), False),  # collinear diagonal, disjoint
        ((0, 0), (2, 2), (1, 1), (3, 3), True),  # collinear diagonal, overlapping
        ((0, 0), (1, 0), (2, -1), (2, 1), False),  # would cross if extended
    ],
)
def test_segment_crossing_cases(p1, p2, q1, q2, expected):
    assert _cross(p1, p2, q1, q2) is expected
    assert _cross(q1, q2, p1, p2) is expected  # symmetric
    assert _cross(p2, p1, q2, q1) is expected  # orientation-free


def test_wrap_angle_interval_is_minus_pi_exclusive_pi_inclusive():
    angles = np.array([-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.1, 2 * math.pi + 0.1])
    wrapped = wrap_angle(angles)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    np.testing.assert_allclose(wrapped, [math.pi, math.pi, math.pi, math.pi, 0.1, 0.1], atol=1e-12)


def test_field_of_view_across_plus_minus_pi():
    heading = np.array([math.pi])  # looking along -x
    fov = np.array(math.radians(60.0))[None]
    inside = np.array([math.radians(170), math.radians(-170), math.pi, -math.pi + 1e-9])
    outside = np.array([math.radians(140), math.radians(-140), 0.0])
    assert in_field_of_view(inside[:, None], heading, fov).all()
    assert not in_field_of_view(outside[:, None], heading, fov).any()
    assert in_field_of_view(np.array([[0.0]]), heading, np.array([2 * math.pi])).all()


def test_bearings_shape_and_undefined_on_camera():
    cameras = np.array([[0.0, 0.0], [1.0, 1.0]])
    points = np.array([[[1.0, 0.0], [1.0, 1.0]]])  # (T=1, M=2, 2)
    b = bearings(points, cameras)
    assert b.shape == (1, 2, 2)
    assert b[0, 0, 0] == pytest.approx(0.0)
    assert b[0, 1, 0] == pytest.approx(math.pi / 4)
    assert b[0, 0, 1] == pytest.approx(-math.pi / 2)
    assert np.isnan(b[0, 1, 1])  # marker exactly on camera 2


def test_occlusion_of_a_wall_between_camera_and_marker():
    cameras = np.array([[0.0, -5.0], [-5.0, 0.0]])
    wall = np.array([[[-1.0, -1.0], [1.0, -1.0]]])
    points = np.array([[[0.0, 0.0]], [[0.0, -3.0]]])  # T=2, M=1
    occluded = occluded_by_obstacles(points, cameras, wall)
    assert occluded.shape == (2, 1, 2)
    assert occluded[0, 0].tolist() == [True, False]
    assert occluded[1, 0].tolist() == [False, False]


def test_occluded_is_the_segment_test_for_planar_scenes():
    rng = np.random.default_rng(0)
    points = rng.uniform(-5.0, 5.0, (6, 4, 2))
    cameras = rng.uniform(-8.0, 8.0, (3, 2))
    walls = rng.uniform(-5.0, 5.0, (4, 2, 2))
    hidden = occluded(points, cameras, walls)
    assert hidden.shape == (6, 4, 3)
    np.testing.assert_array_equal(hidden, occluded_by_obstacles(points, cameras, walls))
    assert hidden.any() and not hidden.all()
    assert not occluded(points, cameras, np.zeros((0, 2, 2))).any()  # no occluders


def test_occluded_names_what_is_not_implemented():
    with pytest.raises(ValueError, match="only planar segments"):
        occluded(np.zeros((1, 1, 3)), np.ones((2, 3)), np.zeros((0, 2, 2)))
