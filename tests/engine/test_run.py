"""End-to-end runs: reproducibility, hooks, recordings, degenerate inputs."""

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from engine import Cancelled, RunSpec, SpecError, run
from engine.result import ARRAY_AXES
from engine.run import check_budget
from engine.sensors import BearingCamera

SMALL = {"scene": {"preset": "seed-cube", "frames": 40}, "filter": {"particles": 300}, "seed": 7}


def _spec(**changes):
    spec = json.loads(json.dumps(SMALL))
    for path, value in changes.items():
        node = spec
        *parents, leaf = path.split("__")
        for key in parents:
            node = node[key]
        node[leaf] = value
    return RunSpec.model_validate(spec)


def _all_finite_json(value):
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite_json(v) for v in value.values())
    if isinstance(value, list):
        return all(_all_finite_json(v) for v in value)
    return True


def test_same_spec_and_seed_give_identical_numbers():
    a, b = run(_spec()), run(_spec())
    for name in a.arrays:
        assert np.array_equal(a.arrays[name], b.arrays[name], equal_nan=True), name
    strip = {"simulation_runtime_s", "filter_runtime_s", "runtime_s"}
    assert {k: v for k, v in a.summary.items() if k not in strip} == {
        k: v for k, v in b.summary.items() if k not in strip
    }


def test_other_seed_gives_other_numbers():
    a, b = run(_spec()), run(_spec(seed=8))
    assert not np.array_equal(a.arrays["bearings_rad"], b.arrays["bearings_rad"], equal_nan=True)
    assert not np.allclose(a.arrays["estimates_m"], b.arrays["estimates_m"])


def test_changing_the_filter_never_changes_the_measurements():
    base = run(_spec())
    for other in (
        _spec(filter__particles=500),
        _spec(filter__method="sis"),
        _spec(filter__resampling="systematic"),
    ):
        result = run(other)
        assert np.array_equal(
            result.arrays["bearings_rad"], base.arrays["bearings_rad"], equal_nan=True
        )
        assert not np.array_equal(result.arrays["estimates_m"], base.arrays["estimates_m"])


def test_result_fields_and_array_shapes():
    result = run(_spec())
    summary = result.summary
    assert summary["frames"] == 40 and summary["marker_count"] == 8 and summary["camera_count"] == 5
    marker = summary["markers"][0]
    for key in (
        "mean_error_mm",
        "std_error_mm",
        "max_error_mm",
        "rmse_mm",
        "p_within_100mm",
        "posterior_mass_within_100mm",
        "max_occluded_cameras",
    ):
        assert key in marker
    assert 0 <= marker["p_within_100mm"] <= 1 and 0 <= marker["posterior_mass_within_100mm"] <= 1
    assert marker["rmse_mm"] >= marker["mean_error_mm"] > 0
    assert set(result.arrays) <= set(ARRAY_AXES)
    assert result.arrays["errors_mm"].shape == (40, 8)
    assert result.arrays["visible"].shape == (40, 8, 5)
    assert result.arrays["cloud_m"].shape == (4, 200, 8, 2)  # frames 0, 10, 20, 30
    assert summary["filter_runtime_s"] > 0
    assert _all_finite_json(result.to_json())


def test_errors_are_the_distance_to_the_truth():
    result = run(_spec())
    a = result.arrays
    expected = 1000 * np.linalg.norm(a["estimates_m"] - a["truth_m"], axis=-1)
    np.testing.assert_allclose(a["errors_mm"], expected)
    assert result.summary["markers"][2]["mean_error_mm"] == pytest.approx(expected[:, 2].mean())


def test_progress_and_cancellation():
    calls = []
    run(_spec(), progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, 40) for k in range(1, 41)]
    with pytest.raises(Cancelled):
        run(_spec(), should_stop=lambda: len(calls) > 45, progress=lambda d, t: calls.append(d))


def test_several_radii():
    result = run(RunSpec.model_validate({**SMALL, "radii_mm": [50, 100, 250.5]}))
    marker = result.summary["markers"][0]
    assert marker["p_within_50mm"] <= marker["p_within_100mm"] <= marker["p_within_250.5mm"]
    assert result.arrays["posterior_mass"].shape == (3, 40, 8)


def test_lost_prior_is_flagged_and_finite():
    """Prior 30 m off with a tiny process noise: likelihoods underflow, nothing becomes NaN."""
    result = run(_spec(filter__prior_offset_m=[30.0, 30.0], filter__process_noise_m=1e-4))
    assert result.summary["degenerate_frames"]
    assert all(m["degenerate_frames"] > 0 for m in result.summary["markers"])
    assert all(np.isfinite(result.arrays[k]).all() for k in ("estimates_m", "ess", "errors_mm"))
    assert _all_finite_json(result.summary)


def test_camera_on_the_marker_path_is_reported_not_crashed():
    # The reference path passes (-10 + 20 t, 1.5 sin(2 pi t)); at t = 0.5 the centre is (0, 0),
    # marker 1 then sits at a known point: put a camera exactly there.
    spec = RunSpec.model_validate(SMALL | {"scene": {"preset": "seed-cube", "frames": 201}})
    truth = run(spec).arrays["truth_m"]
    point = [float(v) for v in truth[100, 0]]
    cameras = [{"position_m": point}, *spec.scene.model_dump()["cameras"]]
    result = run(
        RunSpec.model_validate(
            {"scene": {"preset": "seed-cube", "cameras": cameras}, "filter": {"particles": 200}}
        )
    )
    assert {"frame": 100, "marker": 1, "camera": 1} in result.summary["undefined_bearings"]
    assert not result.arrays["visible"][100, 0, 0]
    assert np.isfinite(result.arrays["estimates_m"]).all()


def test_recorded_bearings_without_truth():
    sim = run(_spec())
    bearings = sim.arrays["bearings_rad"].astype(object)
    bearings[np.isnan(sim.arrays["bearings_rad"])] = None
    cameras = RunSpec.model_validate(SMALL).scene.model_dump()["cameras"]
    spec = RunSpec.model_validate(
        {
            "scene": {"cameras": cameras, "recording": {"bearings_rad": bearings.tolist()}},
            "filter": {"particles": 300},
        }
    )
    result = run(spec)
    assert result.summary["has_truth"] is False
    assert all(m["mean_error_mm"] is None for m in result.summary["markers"])
    # The prior came from triangulating frame 0: the track stays near the simulated truth.
    error = np.linalg.norm(result.arrays["estimates_m"] - sim.arrays["truth_m"], axis=-1)
    assert np.median(error) < 0.5
    assert _all_finite_json(result.to_json())


def test_recorded_bearings_with_truth_give_errors():
    sim = run(_spec())
    bearings = np.where(
        np.isnan(sim.arrays["bearings_rad"]), None, sim.arrays["bearings_rad"].astype(object)
    ).tolist()
    cameras = RunSpec.model_validate(SMALL).scene.model_dump()["cameras"]
    spec = RunSpec.model_validate(
        {
            "scene": {
                "cameras": cameras,
                "recording": {"bearings_rad": bearings, "truth_m": sim.arrays["truth_m"].tolist()},
            },
            "filter": {"particles": 300},
            "seed": 7,
        }
    )
    result = run(spec)
    assert result.summary["markers"][0]["mean_error_mm"] > 0
    # Same measurements, same filter stream and same prior: the same estimates.
    np.testing.assert_allclose(result.arrays["estimates_m"], sim.arrays["estimates_m"])


def test_triangulation_recovers_a_noise_free_point():
    cameras = np.array([[0.0, 15.0], [15.0, 0.0], [-10.0, -10.0]])
    point = np.array([1.0, 2.0])
    d = point - cameras
    bearings = np.arctan2(d[:, 1], d[:, 0])[None, None, :]
    sensor = BearingCamera(positions_m=cameras, noise_std_rad=np.full(3, 0.01))
    np.testing.assert_allclose(sensor.triangulate(bearings)[0, 0], point, atol=1e-9)
    one = bearings.copy()
    one[..., 1:] = np.nan
    assert np.isnan(sensor.triangulate(one)).all()


def test_work_budget():
    spec = _spec(filter__particles=100000)
    with pytest.raises(SpecError) as error:
        check_budget(spec, max_work_units=10_000_000)
    assert error.value.field == "filter.particles"
    assert "100000 x 8 x 5 x 40" in error.value.message  # particles x markers x cameras x T
    with pytest.raises(SpecError):
        run(spec, max_work_units=10_000_000)


def test_prior_needed_when_never_triangulable():
    cameras = [{"position_m": [0.0, 15.0]}]
    scene = {"cameras": cameras, "recording": {"bearings_rad": [[[0.1]], [[0.2]]]}}
    with pytest.raises(ValidationError, match="prior_mean_m"):  # the spec alone decides it
        RunSpec.model_validate({"scene": scene, "filter": {"particles": 10}})
    ok = RunSpec.model_validate(
        {"scene": scene, "filter": {"particles": 10, "prior_mean_m": [[1.0, 1.0]]}}
    )
    assert run(ok).arrays["estimates_m"].shape == (2, 1, 2)
