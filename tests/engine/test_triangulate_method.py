"""The ``triangulate`` method: per-frame position fixes as a filter record, its spline gap
fill, the hold of frames without a fix, and the spec field that chooses the fill."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from engine import RunSpec, run
from engine.filters import FILTERS, FilterHooks
from engine.filters.triangulation import hold_nearest
from engine.gap_fill import spline_fill
from engine.measurement import simulate_capture
from engine.run import build_problem, random_streams
from engine.scene import build_scene
from engine.spec import FilterSpec


def _problem(preset: str, frames: int, seed: int = 2):
    spec = RunSpec.model_validate(
        {"scene": {"preset": preset, "frames": frames}, "filter": {"method": "triangulate"},
         "seed": seed}
    )
    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, random_streams(spec.seed)[0])
    return build_problem(scene, capture, spec.filter)


def test_hold_nearest_against_a_loop():
    rng = np.random.default_rng(0)
    points = rng.standard_normal((30, 4, 3))
    points[rng.random((30, 4)) < 0.5] = np.nan
    points[:5, 1] = np.nan  # a leading gap: held from the first fix after it
    points[-4:, 2, 1] = np.nan  # one NaN coordinate is a missing frame
    held, missing = hold_nearest(points)
    for m in range(4):
        seen = np.flatnonzero(~np.isnan(points[:, m]).any(axis=-1))
        for k in range(30):
            before = seen[seen <= k]
            source = before[-1] if before.size else seen[seen > k][0]
            np.testing.assert_array_equal(held[k, m], points[source, m])
            assert missing[k, m] == (source != k)


@pytest.mark.parametrize("gap_fill", ["none", "spline"])
def test_triangulate_is_the_sensors_fixes_then_the_fill(gap_fill):
    """On a 3D pinhole scene with tall panels (single-camera stretches): the fixes equal the
    sensor's triangulation and Gauss-Newton covariance, the gaps are the spline's (or held),
    and only frames held without a fix are flagged."""
    problem = _problem("lab-8-cams-occluded", 150)
    spec = FilterSpec.model_validate({"method": "triangulate", "gap_fill": gap_fill})
    seen: list[int] = []
    out = FILTERS["triangulate"](
        problem, spec, np.random.default_rng(0),
        FilterHooks(observers=(lambda k, positions, weights: seen.append(k),)),
    )
    points, covariances = problem.sensor.triangulate_with_covariance(problem.measured)
    fixed = np.isfinite(points).all(axis=-1)
    assert (~fixed).any() and fixed.any()  # the panels hide markers from all but one camera
    np.testing.assert_array_equal(out.estimates_m[fixed], points[fixed])
    np.testing.assert_array_equal(out.covariances_m2[fixed], covariances[fixed])
    assert np.isnan(out.covariances_m2[~fixed]).all()
    filled = np.where(fixed[..., None], points, np.nan)
    if gap_fill == "spline":
        filled, _ = spline_fill(filled)
    expected, held = hold_nearest(filled)
    np.testing.assert_array_equal(out.estimates_m, expected)
    assert np.array_equal(out.degenerate, held)
    assert seen == list(range(problem.shape[0]))
    assert np.isfinite(out.estimates_m).all()


def test_spline_fill_beats_holding_on_single_camera_stretches():
    result = {
        gap: run(RunSpec.model_validate({
            "scene": {"preset": "lab-8-cams-occluded", "frames": 200},
            "filter": {"method": "triangulate", "gap_fill": gap}, "seed": 3,
        }))
        for gap in ("none", "spline")
    }
    worst = {gap: max(m.rmse_mm for m in r.run_summary.markers) for gap, r in result.items()}
    assert worst["spline"] < worst["none"]
    assert "centroids_px" in result["spline"].arrays
    summary = result["spline"].run_summary
    assert summary.method == "triangulate" and summary.inconsistent_frame_count == 0


def test_gap_fill_is_triangulates_field_only():
    with pytest.raises(ValidationError, match="gap_fill"):
        FilterSpec.model_validate({"method": "ekf", "gap_fill": "spline"})
    with pytest.raises(ValidationError, match="process_noise_m"):
        FilterSpec.model_validate({"method": "triangulate", "process_noise_m": 0.1})
    assert FilterSpec.model_validate({"method": "triangulate"}).gap_fill == "none"
