"""Offline smoothers: particle smoothers against the exact RTS smoother on a linear-Gaussian
model, RTS against a hand-written one, the genealogy of the fixed-lag smoother, results, specs,
determinism, and the filtered numbers left untouched."""

import json

import numpy as np
import pytest
from pydantic import ValidationError

from engine import RunSpec, SpecError, run
from engine.cli import main
from engine.filters import FILTERS, FilterHooks, FilterOutput
from engine.filters.particle import CloudHistory, MarkerClouds, run_clouds
from engine.smoothing import (
    filter_and_smooth,
    fixed_lag_indices,
    smooth_gaussian,
    smooth_particles,
)
from engine.spec import FilterSpec, method_fields
from tests.engine.linear_gaussian import P0_M, Q_M, gaussian_log_likelihood, kalman_rts, simulate
from tests.engine.linear_gaussian import problem as linear_problem

T, M = 40, 2


def _data(seed=0):
    return simulate(T, M, slice(15, 25), seed)


def _kalman_rts(observations, prior_mean):
    moments = kalman_rts(observations, prior_mean)
    return moments.mean, moments.var, moments.smoothed_mean, moments.smoothed_var


def _problem(prior_mean):
    return linear_problem(prior_mean, T)


_gaussian_log_likelihood = gaussian_log_likelihood


def _linear_gaussian_smoother(smoother, particles, **fields):
    truth, observations = _data()
    prior_mean = truth[0] + 0.02
    spec = FilterSpec(
        particles=particles, process_noise_m=Q_M, prior_std_m=P0_M, smoother=smoother, **fields
    )
    problem = _problem(prior_mean)
    cloud = MarkerClouds(
        problem,
        spec,
        np.random.default_rng(1),
        np.inf,
        log_likelihood=_gaussian_log_likelihood(observations),
    )
    history = cloud.record_history(T)
    run_clouds([cloud], problem, FilterHooks())
    smoothed = smooth_particles([(cloud, history)], problem, spec, np.random.default_rng(2))
    _, _, s_mean, s_var = _kalman_rts(observations, prior_mean)
    return smoothed, s_mean, s_var


@pytest.mark.parametrize(
    ("smoother", "fields", "mean_tol", "var_tol"),
    [
        # S = 400 backward trajectories from N = 2000 particles: a smoothed mean's Monte Carlo
        # error is about sqrt(var / S) = 0.05 std, its mean absolute value 0.04; measured
        # mean |z| 0.057 (exact) and 0.053 (rejection), variance error 8-9%: the bounds leave
        # about 2x.
        ("ffbsi", {"ffbsi_algorithm": "exact", "smoother_trajectories": 400}, 0.12, 0.2),
        ("ffbsi", {"ffbsi_algorithm": "rejection", "smoother_trajectories": 400}, 0.12, 0.2),
        # The genealogy of a bootstrap filter coalesces: 10 frames back, the N = 2000 particles
        # have few distinct ancestors, so a larger Monte Carlo error (measured mean |z| 0.125,
        # variance error 18%); the bounds leave 2x.
        ("fixed_lag", {"smoother_lag_frames": 10}, 0.25, 0.36),
    ],
)
def test_particle_smoothers_agree_with_rts(smoother, fields, mean_tol, var_tol):
    smoothed, s_mean, s_var = _linear_gaussian_smoother(smoother, 2000, **fields)
    z = np.abs(smoothed.estimates_m - s_mean) / np.sqrt(s_var)
    assert z.mean() < mean_tol, z.mean()
    assert z.max() < 6 * mean_tol, z.max()
    pf_var = np.stack(
        [smoothed.covariances_m2[..., 0, 0], smoothed.covariances_m2[..., 1, 1]], axis=-1
    )
    relative = np.abs(pf_var / s_var - 1)
    assert relative.mean() < var_tol, relative.mean()
    # Mid-gap (marker 2 unobserved in frames 15-24) the smoothed spread is the exact one.
    assert np.all(np.abs(pf_var[19, 1] / s_var[19, 1] - 1) < 0.4)


def test_particle_smoother_is_worse_with_few_trajectories():
    """The oracle comparison can fail: 5 backward trajectories miss the tolerance above
    (measured mean |z| 0.32)."""
    smoothed, s_mean, s_var = _linear_gaussian_smoother(
        "ffbsi", 2000, ffbsi_algorithm="exact", smoother_trajectories=5
    )
    z = np.abs(smoothed.estimates_m - s_mean) / np.sqrt(s_var)
    assert z.mean() > 0.12


def test_rts_from_filter_outputs_equals_hand_written_rts():
    truth, observations = _data()
    prior_mean = truth[0]
    mean, var, s_mean, s_var = _kalman_rts(observations, prior_mean)
    covariances = var[..., None] * np.eye(2)  # (T, M, 2, 2): independent coordinates
    output = FilterOutput(
        estimates_m=mean,
        covariances_m2=covariances,
        ess=np.ones((T, M)),
        resampled=np.zeros((T, M), bool),
        degenerate=np.zeros((T, M), bool),
    )
    spec = FilterSpec(method="kf", process_noise_m=Q_M, prior_std_m=P0_M, smoother="rts")
    smoothed = smooth_gaussian(output, None, _problem(prior_mean), spec)
    np.testing.assert_allclose(smoothed.estimates_m, s_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        smoothed.covariances_m2, s_var[..., None] * np.eye(2), rtol=1e-10, atol=1e-15
    )


def test_fixed_lag_traces_the_genealogy():
    """3 frames, 3 particles, one column: parents[k, i] is the frame-k parent of particle i of
    frame k + 1."""
    history = CloudHistory.allocate(3, 3, 1, 2)
    history.parents[0, :, 0] = [2, 2, 0]
    history.parents[1, :, 0] = [1, 0, 0]
    out, weight_frames = fixed_lag_indices(history, 1)
    np.testing.assert_array_equal(weight_frames, [1, 2, 2])
    np.testing.assert_array_equal(out[2, :, 0], [0, 1, 2])
    np.testing.assert_array_equal(out[1, :, 0], [1, 0, 0])  # frame-2 particles' parents
    np.testing.assert_array_equal(out[0, :, 0], [2, 2, 0])  # frame-1 particles' parents
    out, weight_frames = fixed_lag_indices(history, 5)  # lag beyond the run: final cloud
    np.testing.assert_array_equal(weight_frames, [2, 2, 2])
    np.testing.assert_array_equal(out[0, :, 0], [2, 2, 2])  # parents[0][parents[1]]


def _spec(method="bootstrap", smoother="none", preset="corridor-5-cams", **fields):
    return RunSpec.model_validate(
        {
            "scene": {"preset": preset, "frames": 50},
            "filter": method_fields(
                {"method": method, "particles": 300, "smoother": smoother, **fields}
            ),
            "seed": 3,
            "cloud_particles": 20,
        }
    )


FILTERED = ("estimates_m", "covariances_m2", "ess", "errors_mm", "posterior_mass", "cloud_m")


@pytest.mark.parametrize(
    ("method", "smoother", "fields"),
    [
        ("bootstrap", "ffbsi", {}),
        ("sis", "fixed_lag", {}),
        ("regularized", "ffbsi", {}),
        ("rigid", "ffbsi", {"rigid_markers": [1, 2, 3, 4, 5, 6], "layout_jitter_m": 0.001}),
        ("rigid", "fixed_lag", {}),
        ("bootstrap", "ffbsi", {"motion_model": "constant_velocity"}),
        ("kf", "rts", {}),
        ("kf", "rts", {"motion_model": "constant_velocity"}),
        ("ekf", "rts", {"motion_model": "constant_velocity"}),
        ("iekf", "rts", {"motion_model": "constant_velocity"}),
        ("ukf", "rts", {"motion_model": "constant_velocity"}),
    ],
)
def test_smoother_leaves_the_filter_untouched_and_is_deterministic(method, smoother, fields):
    plain = run(_spec(method, **fields))
    smoothed = run(_spec(method, smoother, **fields))
    for name in FILTERED:
        np.testing.assert_array_equal(smoothed.arrays[name], plain.arrays[name], err_msg=name)
    again = run(_spec(method, smoother, **fields))
    for name in ("smoothed_estimates_m", "smoothed_covariances_m2", "smoothed_errors_mm"):
        assert smoothed.arrays[name].shape[:2] == (50, 8)
        assert np.isfinite(smoothed.arrays[name]).all()
        np.testing.assert_array_equal(again.arrays[name], smoothed.arrays[name])
    summary = smoothed.summary
    assert summary["smoother"] == smoother and summary["smoother_runtime_s"] >= 0
    assert summary["smoother_info"]["memory_bytes"] > 0
    for row in summary["markers"]:
        for key in ("mean_error_mm", "std_error_mm", "max_error_mm", "rmse_mm", "p_within_100mm"):
            assert row["smoothed"][key] is not None
    json.dumps(smoothed.to_json(), allow_nan=False)
    assert "smoothed_estimates_m" not in plain.arrays and plain.summary["smoother"] == "none"


def test_smoothing_beats_filtering_through_the_corridor():
    """corridor-5-cams breaks the 2-camera hypothesis; the smoothers use the frames after."""
    rows = {
        smoother: run(_spec("bootstrap", smoother, particles=1000)).summary["markers"]
        for smoother in ("ffbsi", "fixed_lag")
    }
    for markers in rows.values():
        filtered = np.mean([m["rmse_mm"] for m in markers])
        smoothed = np.mean([m["smoothed"]["rmse_mm"] for m in markers])
        assert smoothed < 0.8 * filtered


@pytest.mark.parametrize(
    ("method", "smoother"),
    [("bootstrap", "rts"), ("kf", "ffbsi"), ("ekf", "fixed_lag"), ("grid", "ffbsi")],
)
def test_unsupported_smoother_is_a_spec_error(method, smoother):
    # The spec's per-method Literal refuses it; the method's record too (engine.filters).
    with pytest.raises(ValidationError, match="smoother") as caught:
        _spec(method, smoother)
    assert caught.value.errors()[0]["loc"][:2] == ("filter", "smoother")
    with pytest.raises(SpecError, match=r"filter\.smoother"):
        FILTERS[method].check_spec(FilterSpec.model_construct(method=method, smoother=smoother))


def test_smoother_fields_are_validated():
    with pytest.raises(ValidationError, match="smoother"):
        FilterSpec(smoother="bogus")
    with pytest.raises(ValidationError, match="smoother_trajectories"):
        FilterSpec(smoother="ffbsi", smoother_trajectories=0)


def test_filter_and_smooth_matches_the_registered_filter():
    spec = _spec("bootstrap", "ffbsi")
    from engine.measurement import simulate_capture
    from engine.run import build_problem, random_streams
    from engine.scene import build_scene

    measurement_rng, _ = random_streams(spec.seed)
    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, measurement_rng)
    problem = build_problem(scene, capture, spec.filter)
    out, smoothed, _, _ = filter_and_smooth(
        problem, spec.filter, np.random.default_rng(5), FilterHooks()
    )
    reference = FILTERS["bootstrap"](problem, spec.filter, np.random.default_rng(5), FilterHooks())
    np.testing.assert_array_equal(out.estimates_m, reference.estimates_m)
    assert smoothed.info["trajectories"] == 30  # N // 10


def test_cli_runs_a_smoother(capsys, tmp_path):
    path = tmp_path / "out.json"
    status = main(
        [
            "run",
            "--preset",
            "seed-cube",
            "--particles",
            "200",
            "--frames",
            "30",
            "--smoother",
            "ffbsi",
            "--smoother-trajectories",
            "20",
            "--quiet",
            "--json",
            str(path),
        ]
    )
    assert status == 0
    printed = capsys.readouterr().out
    assert "smoothed ERM mm" in printed and "smoother (ffbsi)" in printed
    result = json.loads(path.read_text())
    assert result["smoother_info"]["trajectories"] == 20
    assert result["markers"][0]["smoothed"]["p_within_100mm"] is not None
    assert "smoothed_errors_mm" in result["arrays"]
    assert main(["run", "--method", "kf", "--smoother", "ffbsi", "--frames", "10", "--quiet"]) == 2


def test_beyond_study_has_smoothed_columns_and_the_bound():
    from engine.studies import STUDIES, run_study

    study = STUDIES["beyond"]
    points = [
        (v, {**o, "scene": {**o["scene"], "frames": 30}})
        for v, o in study.points
        if v["preset"] == "corridor-5-cams"
        and v["noise_std_rad"] == "pi/180"
        and v["method"] in ("bootstrap", "rigid")
    ]
    small = type(study)(study.name, study.parameter, points, study.description)
    rows = run_study(small, repeats=2, particles=100)
    assert [r["method"] for r in rows] == ["bootstrap", "rigid"]
    assert [r["smoother"] for r in rows] == ["ffbsi", "fixed_lag"]
    for row in rows:
        assert row["worst_smoothed_mean_error_mm"] > 0 and row["smoother_runtime_s"] > 0
        assert row["max_rmse_pcrb_ratio"] > 0 and row["max_smoothed_rmse_pcrb_ratio"] > 0
        for m in row["markers"]:
            assert m["rmse_pcrb_ratio"] > 0 and m["smoothed_rmse_pcrb_ratio"] > 0
            assert m["pcrb_rmse_mm"] > m["smoothed_pcrb_rmse_mm"] > 0
            assert m["smoothed_p_within_100mm"] is not None
    json.dumps(rows, allow_nan=False)


@pytest.mark.parametrize("smoother", ["ffbsi", "fixed_lag"])
def test_rigid_smoother_fills_the_corridor_better_than_the_filter(smoother):
    """The rigid pose filter through corridor-5-cams' broken-hypothesis frames: smoothing the
    pose (FFBSi with the constant-velocity density, or the genealogy) lowers every marker's
    RMSE and the worst error (5000 particles over 5 seeds: see the report's table)."""
    spec = RunSpec.model_validate(
        {
            "scene": {"preset": "corridor-5-cams", "frames": 120},
            "filter": {
                "method": "rigid",
                "rigid_noise": "fixed",  # the filter of the report's table
                "particles": 1000,
                "smoother": smoother,
            },
            "seed": 0,
            "cloud_particles": 0,
        }
    )
    rows = run(spec).summary["markers"]
    assert all(m["smoothed"]["rmse_mm"] < m["rmse_mm"] for m in rows)
    assert max(m["smoothed"]["max_error_mm"] for m in rows) < max(
        m["max_error_mm"] for m in rows
    )
    assert min(m["smoothed"]["p_within_100mm"] for m in rows) >= 0.9


def test_smoother_honours_the_stop_check():
    from engine import Cancelled

    calls = []

    def stop_after_forward() -> bool:
        calls.append(1)
        return len(calls) > 49  # the forward pass asks 49 times (between its 50 frames)

    with pytest.raises(Cancelled, match="smoothing"):
        run(_spec("bootstrap", "ffbsi"), should_stop=stop_after_forward)


@pytest.mark.parametrize(
    ("method", "fields"),
    [
        ("bootstrap", {"motion_model": "constant_velocity"}),
        ("sis", {}),
        ("rigid", {"rigid_noise": "fixed", "layout_jitter_m": 0.001, "rigid_markers": [1, 2, 3]}),
    ],
)
def test_backward_kernel_is_the_clouds_motion_model(method, fields):
    """The smoother asks each cloud for (F, Q_b) and the cloud answers from its motion model:
    the per-marker model's, or the pose's (at its noise levels with fixed noise)."""
    from engine.motion_models import motion_model_of, pose_motion_of

    spec = RunSpec.model_validate({
        "scene": {"preset": "seed-cube", "frames": 5},
        "filter": {"method": method, "particles": 100, "smoother": "ffbsi", **fields},
    })
    problem = _tiny_problem(spec)
    clouds = FILTERS[method].clouds(problem, spec.filter, np.random.default_rng(0))
    for cloud in clouds:
        cloud.record_history(5)
    run_clouds(clouds, problem, FilterHooks())
    dt = problem.frame_period_s
    for cloud in clouds:
        F, Qb = cloud.backward_kernel()
        if method == "rigid" and cloud is clouds[0]:
            model = pose_motion_of(spec.filter, dt, 2 * cloud.markers.size)
        else:
            model = motion_model_of(spec.filter, dt)
        np.testing.assert_array_equal(F, model.transition())
        np.testing.assert_allclose(Qb, model.backward_covariance(), rtol=1e-12)
    assert len(clouds) == (2 if method == "rigid" else 1)


def _tiny_problem(spec):
    from engine.measurement import simulate_capture
    from engine.run import build_problem, random_streams
    from engine.scene import build_scene

    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, random_streams(spec.seed)[0])
    return build_problem(scene, capture, spec.filter)
