"""The 2-camera hypothesis made geometric: the crossing angle of two lines of sight, the
per-frame observability of each marker, and runs where the thesis' count check holds while
the cameras cannot place the markers (co-located cameras, cameras on the path's line)."""

import itertools
import math

import numpy as np
import pytest
from pydantic import ValidationError

from engine.geometry import crossing_angle_rad
from engine.metrics import observability_violations, observable_markers
from engine.result import ARRAY_AXES
from engine.run import run
from engine.spec import RunSpec


def test_crossing_angle_against_hand_geometry():
    origin = np.array([0.0, 0.0])
    # Cameras on the x and y axes: lines of sight cross at a right angle.
    assert crossing_angle_rad(origin, np.array([5.0, 0.0]), np.array([0.0, -3.0])) == (
        pytest.approx(math.pi / 2)
    )
    # Cameras on either side of the point on one line: opposite rays, the same line: 0.
    assert crossing_angle_rad(origin, np.array([-4.0, 0.0]), np.array([7.0, 0.0])) == 0.0
    # Two cameras at one point: 0.
    assert crossing_angle_rad(origin, np.array([2.0, 2.0]), np.array([2.0, 2.0])) == 0.0
    # 30 degrees: (1, 0) and (cos 30, sin 30) seen from the point; lines, so 150 -> 30 too.
    c30 = np.array([math.cos(math.pi / 6), math.sin(math.pi / 6)])
    assert crossing_angle_rad(origin, np.array([1.0, 0.0]), 10 * c30) == pytest.approx(
        math.pi / 6
    )
    assert crossing_angle_rad(origin, np.array([1.0, 0.0]), -3 * c30) == pytest.approx(
        math.pi / 6
    )
    # A point 1 m off the middle of a 2 m baseline: 2 atan(1) = 90 degrees.
    assert crossing_angle_rad(
        np.array([0.0, 1.0]), np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    ) == pytest.approx(math.pi / 2)
    # A point on a camera has no line of sight: NaN, never a number.
    assert math.isnan(
        float(crossing_angle_rad(origin, np.array([0.0, 0.0]), np.array([1.0, 0.0])))
    )


def _observable_loop(points_m, cameras_m, visible, min_deg):
    """Oracle: plain loops over frames, markers and camera pairs, angles from acos."""
    frames, markers, cameras = visible.shape
    out = np.zeros((frames, markers), dtype=bool)
    for k in range(frames):
        for m in range(markers):
            px, py = points_m[k, m]
            for a, b in itertools.combinations(range(cameras), 2):
                if not (visible[k, m, a] and visible[k, m, b]):
                    continue
                ux, uy = px - cameras_m[a, 0], py - cameras_m[a, 1]
                vx, vy = px - cameras_m[b, 0], py - cameras_m[b, 1]
                nu, nv = math.hypot(ux, uy), math.hypot(vx, vy)
                if nu == 0 or nv == 0 or math.isnan(nu) or math.isnan(nv):
                    continue
                cosine = min(1.0, abs(ux * vx + uy * vy) / (nu * nv))
                if math.degrees(math.acos(cosine)) >= min_deg:
                    out[k, m] = True
    return out


@pytest.mark.parametrize("min_deg", [0.5, 5.0, 30.0, 60.0, 89.0])
@pytest.mark.parametrize("chunk_elements", [1, 50, 1 << 18])
def test_observable_markers_vectorised_equals_the_loop_oracle(min_deg, chunk_elements):
    rng = np.random.default_rng(7)
    cameras = np.vstack([rng.uniform(-10, 10, (9, 2)), [[3.0, 3.0], [3.0, 3.0]]])  # a pair
    points = rng.uniform(-6, 6, (40, 6, 2))
    points[3, 2] = np.nan  # an unknown position
    points[4, 1] = cameras[0]  # a marker on a camera
    points[5, 0] = [0.0, 3.0]  # on the line of the co-located pair and camera 1 at (-3, 3)
    cameras[1] = [-3.0, 3.0]
    visible = rng.random((40, 6, cameras.shape[0])) < 0.3
    visible[5, 0] = False
    visible[5, 0, [1, 9, 10]] = True  # opposite sides of the point on one line: 0 degrees
    got = observable_markers(points, cameras, visible, min_deg, chunk_elements=chunk_elements)
    expected = _observable_loop(points, cameras, visible, min_deg)
    assert got.shape == (40, 6) and got.dtype == np.bool_
    np.testing.assert_array_equal(got, expected)
    assert 0 < got.sum() < got.size  # both outcomes occur: the comparison means something
    assert not got[3, 2] and not got[5, 0]


def test_observable_needs_two_seeing_cameras_at_the_angle():
    cameras = np.array([[-10.0, 0.0], [10.0, 0.0], [0.0, -10.0]])
    points = np.zeros((3, 1, 2))
    visible = np.array(
        [
            [[True, True, False]],  # the two on the x axis only: one line, 0 degrees
            [[True, False, True]],  # 90 degrees
            [[False, False, True]],  # one camera
        ]
    )
    observable = observable_markers(points, cameras, visible, 5.0)
    assert observable[:, 0].tolist() == [False, True, False]
    evaluated = np.array([[True], [True], [False]])
    assert observability_violations(observable, evaluated) == [0]


CO_LOCATED = {
    "scene": {
        "preset": "seed-cube",
        "cameras": [{"position_m": [0.0, -15.0]}] * 5,
        "obstacles": [],
    },
    "filter": {"particles": 1000},
    "seed": 1,
}
SPREAD = {
    "scene": {"preset": "seed-cube", "obstacles": []},
    "filter": {"particles": 1000},
    "seed": 1,
}
COLLINEAR = {
    "scene": {
        "cameras": [{"position_m": [-20.0, 0.0]}, {"position_m": [20.0, 0.0]}],
        "body": {"kind": "markers", "offsets_m": [[0.0, 0.0]]},
        "motion": {"kind": "line", "start_m": [-5.0, 0.0], "end_m": [5.0, 0.0]},
        "frames": 100,
    },
    "filter": {"particles": 1000},
    "seed": 1,
}


def test_co_located_cameras_pass_the_count_check_but_are_not_observable():
    result = run(RunSpec.model_validate(CO_LOCATED))
    summary = result.summary
    assert summary["hypothesis_holds"] and summary["hypothesis_violations"] == []
    assert summary["observable_holds"] is False
    assert summary["observability_violations"] == list(range(201))
    assert summary["min_crossing_angle_deg"] == 5.0
    assert all(m["unobservable_frames"] == 201 for m in summary["markers"])
    assert not result.arrays["observable"].any()
    # The same body and path seen by the preset's five spread cameras is observable, and
    # the error shows what the geometric check says: co-located cameras cannot place it.
    spread = run(RunSpec.model_validate(SPREAD)).summary
    assert spread["hypothesis_holds"] and spread["observable_holds"]
    assert all(m["unobservable_frames"] == 0 for m in spread["markers"])
    co_erm = np.mean([m["mean_error_mm"] for m in summary["markers"]])
    spread_erm = np.mean([m["mean_error_mm"] for m in spread["markers"]])
    assert co_erm > 500 and co_erm > 3 * spread_erm


def test_collinear_cameras_on_a_straight_path_are_not_observable():
    result = run(RunSpec.model_validate(COLLINEAR))
    summary = result.summary
    assert summary["hypothesis_holds"]
    assert not summary["observable_holds"]
    assert summary["observability_violations"] == list(range(100))
    assert summary["markers"][0]["unobservable_frames"] == 100
    # The position along the line is undetermined: metres of error.
    assert summary["markers"][0]["mean_error_mm"] > 1000


def test_the_threshold_decides_and_the_array_is_registered():
    # A marker 1 m beside the 40 m baseline: the lines of sight cross at
    # atan(1 / (x + 20)) + atan(1 / (20 - x)), 5.72 degrees at the middle, 6.10 at x = +-5.
    spec = {
        **COLLINEAR,
        "scene": {
            **COLLINEAR["scene"],
            "body": {"kind": "markers", "offsets_m": [[0.0, 1.0]]},
        },
        "filter": {"particles": 50},
        "min_crossing_angle_deg": 6,
    }
    result = run(RunSpec.model_validate(spec))
    observable = result.arrays["observable"][:, 0]
    x, y = result.arrays["truth_m"][:, 0, 0], result.arrays["truth_m"][:, 0, 1]
    hand = np.degrees(np.arctan(y / (x + 20)) + np.arctan(y / (20 - x))) >= 6
    np.testing.assert_array_equal(observable, hand)
    assert observable[0] and not observable[50] and observable[-1]
    assert result.summary["observability_violations"] == np.flatnonzero(~hand).tolist()
    assert "observable" in ARRAY_AXES and result.arrays["observable"].shape == (100, 1)
    loose = run(RunSpec.model_validate({**spec, "min_crossing_angle_deg": 5.0}))
    assert loose.summary["observable_holds"]
    assert loose.summary["min_crossing_angle_deg"] == 5.0


def test_without_truth_the_geometry_comes_from_the_estimates():
    truth = run(RunSpec.model_validate({**CO_LOCATED, "filter": {"particles": 50}}))
    bearings = truth.arrays["bearings_rad"][:20]
    recorded = {
        "scene": {
            "cameras": [{"position_m": [0.0, -15.0]}] * 5,
            "recording": {
                "bearings_rad": [
                    [[None if math.isnan(z) else float(z) for z in row] for row in frame]
                    for frame in bearings
                ]
            },
        },
        "filter": {"particles": 50, "prior_mean_m": truth.arrays["truth_m"][0].tolist()},
    }
    summary = run(RunSpec.model_validate(recorded)).summary
    assert not summary["has_truth"]
    assert summary["hypothesis_holds"] and not summary["observable_holds"]
    assert summary["observability_violations"] == list(range(20))


@pytest.mark.parametrize("value", [0, -1.0, 90.5, True, "5", None])
def test_min_crossing_angle_is_bounded_and_strict(value):
    with pytest.raises(ValidationError) as error:
        RunSpec.model_validate({"scene": {"preset": "seed-cube"}, "min_crossing_angle_deg": value})
    assert error.value.errors()[0]["loc"] == ("min_crossing_angle_deg",)
    assert RunSpec.model_validate(
        {"scene": {"preset": "seed-cube"}, "min_crossing_angle_deg": 90}
    ).min_crossing_angle_deg == 90.0


def test_lines_near_the_wrap_of_their_direction_still_cross_at_a_small_angle():
    # From (-10, +-0.1) to the origin: directions -0.01 and +0.01 rad, i.e. pi - 0.01 and 0.01
    # as lines; they cross at 0.02 rad = 1.146 degrees.
    cameras = np.array([[-10.0, 0.1], [-10.0, -0.1]])
    points = np.zeros((1, 1, 2))
    visible = np.ones((1, 1, 2), dtype=bool)
    assert math.degrees(float(crossing_angle_rad(points[0, 0], *cameras))) == pytest.approx(
        2 * math.degrees(math.atan(0.01)))
    assert observable_markers(points, cameras, visible, 1.0)[0, 0]
    assert not observable_markers(points, cameras, visible, 1.2)[0, 0]
