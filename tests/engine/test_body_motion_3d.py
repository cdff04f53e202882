"""3D truth and marker normals from the spec (engine.body_motion over engine.poses3d)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.body_motion import (
    marker_normals_over_time,
    marker_truth,
    self_occlusion_half_angle_deg,
)
from engine.poses3d import figure_eight_loop_length_m, random_walk_3d
from engine.spec import SceneSpec

PINHOLE = {"kind": "pinhole", "position_m": [4.5, 0, 2.6], "look_at_m": [0, 0, 0.9],
           "focal_px": 1400, "image_size_px": [2048, 1088]}
OFFSETS_2D = [[0.0, 0.0], [0.3, 0.1], [-0.2, 0.25]]
FRAMES, PERIOD = 60, 0.01


def _truth(body, motion, dimension=3, frames=FRAMES, period=PERIOD):
    camera = PINHOLE if dimension == 3 else {"position_m": [0, 10]}
    spec = SceneSpec.model_validate({"cameras": [camera], "body": body, "motion": motion,
                                     "frames": frames, "frame_period_s": period})
    truth = marker_truth(spec.body, spec.motion, spec.frames, spec.frame_period_s,
                         spec.dimension)
    normals = marker_normals_over_time(spec.body, spec.motion, spec.frames, spec.frame_period_s)
    return spec, truth, normals


@pytest.mark.parametrize(
    ("planar", "spatial"),
    [
        ({"kind": "line", "start_m": [0, 0], "end_m": [3, 1], "rotation_rate_rad_s": 1.3},
         {"kind": "line", "start_m": [0, 0, 0], "end_m": [3, 1, 0], "rotation_rate_rad_s": 1.3}),
        ({"kind": "circle", "radius_m": 2, "centre_m": [1, 2], "revolutions": 0.7,
          "start_angle_rad": 0.4, "rotation_rad": 0.2},
         {"kind": "circle", "radius_m": 2, "centre_m": [1, 2, 0], "revolutions": 0.7,
          "start_angle_rad": 0.4, "rotation_rad": 0.2}),
        ({"kind": "waypoints", "points_m": [[0, 0], [1, 2], [3, 1], [2, 0]],
          "rotation_rate_rad_s": -2.0},
         {"kind": "waypoints", "points_m": [[0, 0, 0], [1, 2, 0], [3, 1, 0], [2, 0, 0]],
          "rotation_rate_rad_s": -2.0}),
        ({"kind": "reference"}, {"kind": "reference"}),
    ],
)
def test_a_planar_motion_in_3d_is_the_planar_truth_in_its_plane(planar, spatial):
    """Oracle: the planar engine. Offsets with z = 0 and a yaw about z give the planar truth."""
    _, flat, _ = _truth({"kind": "markers", "offsets_m": OFFSETS_2D}, planar, dimension=2)
    body3 = {"kind": "markers", "offsets_m": [[*o, 0.0] for o in OFFSETS_2D]}
    _, truth, normals = _truth(body3, spatial)
    assert truth.shape == (FRAMES, 3, 3) and normals is None
    np.testing.assert_allclose(truth[..., :2], flat, atol=1e-12)
    np.testing.assert_allclose(truth[..., 2], 0.0, atol=1e-12)


def test_spin_orientation_is_scipys_rotation_about_a_fixed_axis():
    axis, rate, start = np.array([1.0, 2.0, 2.0]), 3.0, np.array([0.1, -0.2, 0.3])
    offsets = [[0.2, 0.0, 0.0], [0.0, 0.1, 0.05], [0.0, 0.0, -0.3]]
    motion = {"kind": "line", "start_m": [0, 0, 1], "end_m": [1, 2, 1.5],
              "orientation": {"kind": "spin", "axis": axis.tolist(), "rate_rad_s": rate,
                              "initial_rotvec_rad": start.tolist()}}
    _, truth, _ = _truth({"kind": "markers", "offsets_m": offsets}, motion)
    t = np.arange(FRAMES) * PERIOD
    centre = np.array([0, 0, 1]) + (t / t[-1])[:, None] * np.array([1, 2, 0.5])
    for k in (0, 17, FRAMES - 1):
        rotation = Rotation.from_rotvec(rate * t[k] * axis / 3.0) * Rotation.from_rotvec(start)
        np.testing.assert_allclose(truth[k], centre[k] + rotation.apply(offsets), atol=1e-12)


def test_waypoint_orientations_hit_their_keys_and_hold_outside():
    keys = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]
    motion = {"kind": "circle", "radius_m": 1.0, "centre_m": [0, 0, 1],
              "orientation": {"kind": "waypoints", "times_s": [0.1, 0.2, 0.4],
                              "rotvecs_rad": keys}}
    offsets = [[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.3]]
    _, truth, _ = _truth({"kind": "markers", "offsets_m": offsets}, motion)
    relative = truth - truth[:, :1]
    for frame, key in ((10, 0), (20, 1), (40, 2), (0, 0), (59, 2)):
        expected = Rotation.from_rotvec(keys[key]).apply(np.asarray(offsets) - offsets[0])
        np.testing.assert_allclose(relative[frame], expected, atol=1e-12)


def test_3d_circle_is_horizontal_at_its_centre_height():
    _, truth, _ = _truth({"kind": "cube", "edge_m": 0.5},
                         {"kind": "circle", "radius_m": 2.5, "centre_m": [1, -1, 1.2]})
    centre = truth.mean(axis=1)
    np.testing.assert_allclose(np.hypot(centre[:, 0] - 1, centre[:, 1] + 1), 2.5, atol=1e-12)
    np.testing.assert_allclose(centre[:, 2], 1.2, atol=1e-12)


def test_figure_eight_mean_speed_over_one_loop():
    size, speed = (3.0, 1.0), 1.3
    period = figure_eight_loop_length_m(size) / speed
    frames = 2001
    motion = {"kind": "figure_eight", "centre_m": [0, 0, 1], "size_m": list(size),
              "mean_speed_m_s": speed, "yaw_follows_path": False}
    _, truth, _ = _truth({"kind": "markers", "offsets_m": [[0, 0, 0]]}, motion, frames=frames,
                         period=period / (frames - 1))
    path = truth[:, 0]
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length / period == pytest.approx(speed, rel=1e-5)
    np.testing.assert_allclose(path[-1], path[0], atol=1e-9)  # one full loop
    assert np.ptp(path[:, 0]) == pytest.approx(3.0, rel=1e-4)
    assert np.ptp(path[:, 1]) == pytest.approx(1.0, rel=1e-4)


def test_cube_in_3d_is_the_real_cube_with_outward_normals():
    spec, truth, normals = _truth({"kind": "cube", "visibility_half_angle_deg": 70},
                                  {"kind": "line", "start_m": [0, 0, 1], "end_m": [2, 1, 1],
                                   "orientation": {"kind": "spin", "axis": [1, 1, 0],
                                                   "rate_rad_s": 2.0}})
    assert self_occlusion_half_angle_deg(spec.body, spec.motion) == 70
    centre = truth.mean(axis=1, keepdims=True)
    edges = np.linalg.norm(truth[:, 1] - truth[:, 0], axis=-1)
    np.testing.assert_allclose(edges, 2.1, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(truth - centre, axis=-1), 2.1 * np.sqrt(3) / 2)
    outward = (truth - centre) / np.linalg.norm(truth - centre, axis=-1, keepdims=True)
    np.testing.assert_allclose(normals, outward, atol=1e-12)


def test_marker_body_normals_turn_with_the_body_and_are_unit():
    body = {"kind": "markers", "offsets_m": [[0.1, 0, 0], [0, 0.1, 0]],
            "normals": [[0, 0, 2.0], [1.0, 1.0, 0]], "visibility_half_angle_deg": 80}
    spin = {"kind": "spin", "axis": [0, 1, 0], "rate_rad_s": 1.5}
    _, _, normals = _truth(body, {"kind": "line", "start_m": [0, 0, 0], "end_m": [1, 0, 0],
                                  "orientation": spin})
    t = np.arange(FRAMES) * PERIOD
    rotation = Rotation.from_rotvec(1.5 * t[:, None] * np.array([0, 1, 0]))
    expected = np.stack([rotation.apply([0, 0, 1.0]),
                         rotation.apply(np.array([1.0, 1.0, 0]) / np.sqrt(2))], axis=1)
    np.testing.assert_allclose(normals, expected, atol=1e-12)
    # Without a half-angle there is no self-occlusion: no normals.
    quiet = {k: v for k, v in body.items() if k != "visibility_half_angle_deg"}
    assert _truth(quiet, {"kind": "line", "start_m": [0, 0, 0], "end_m": [1, 0, 0]})[2] is None


def test_random_walk_in_3d_is_poses3d_walk_with_the_motions_seed():
    offsets = [[0, 0, 0], [0.5, 0, 0.1]]
    motion = {"kind": "random_walk", "start_m": [1, 2, 3], "step_std_m": 0.02, "seed": 7}
    _, truth, _ = _truth({"kind": "markers", "offsets_m": offsets}, motion)
    rng = np.random.default_rng(np.random.SeedSequence(7))
    expected = random_walk_3d(np.array([1, 2, 3]) + np.array(offsets), 0.02, FRAMES, rng)
    np.testing.assert_array_equal(truth, expected)
    # The default start is the origin in 3D as in 2D.
    _, origin, _ = _truth({"kind": "markers", "offsets_m": offsets},
                          {"kind": "random_walk", "step_std_m": 0.02, "seed": 7})
    np.testing.assert_allclose(origin, expected - np.array([1, 2, 3]), atol=1e-12)


def test_explicit_segment_normals_point_away_from_the_segment_centroid():
    rng = np.random.default_rng(5)
    positions = rng.normal(size=(6, 5, 3))
    positions[2, 1] = np.nan  # a missing sample: left out of its segment's centroid
    rows = [[None if np.isnan(p[0]) else p.tolist() for p in frame] for frame in positions]
    rows = [[p if p is not None else [None, None, None] for p in frame] for frame in rows]
    motion = {"kind": "explicit", "positions_m": rows, "segments": [[1, 2, 3], [5]],
              "visibility_half_angle_deg": 75}
    spec = SceneSpec.model_validate({"cameras": [PINHOLE], "motion": motion})
    normals = marker_normals_over_time(None, spec.motion, spec.frames, spec.frame_period_s)
    assert normals is not None and normals.shape == (6, 5, 3)
    for k in range(6):
        members = [m for m in (0, 1, 2) if not np.isnan(positions[k, m, 0])]
        centroid = positions[k, members].mean(axis=0)
        for m in range(5):
            if m in members:
                away = positions[k, m] - centroid
                np.testing.assert_allclose(normals[k, m], away / np.linalg.norm(away))
            else:  # not in a segment, not recorded, or alone in its segment
                assert np.isnan(normals[k, m]).all()
    assert self_occlusion_half_angle_deg(None, spec.motion) == 75
