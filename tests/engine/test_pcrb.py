"""The posterior Cramér-Rao bound: exact on linear-Gaussian models, behaviour under occlusion,
in every result with truth, and the bootstrap filter's near-optimality on a random-walk truth."""

import json
import math

import numpy as np
import pytest

from engine import RunSpec, run
from engine.body_motion import random_walk_truth
from engine.motion_models import ConstantVelocity
from engine.pcrb import (
    information_recursion,
    measurement_information,
    rmse_bound_mm,
    sensor_pcrb_series_mm,
    smoothing_recursion,
    tichavsky_recursion,
)
from engine.presets import ring_cameras
from engine.sensors import BearingCamera
from engine.spec import RandomWalkMotion

T, M = 60, 3
Q_M, R_M, P0_M = 0.1, 0.08, 0.05


def _observed_mask(seed=0):
    rng = np.random.default_rng(seed)
    seen = rng.random((T, M)) > 0.2
    seen[20:30, 1] = False
    return seen


def _scalar_kalman_and_rts(seen):
    """Variances of the exact KF and RTS smoother of x_k = x_{k-1} + q w, y_k = x_k + r v."""
    filt, pred = np.empty((T, M)), np.empty((T, M))
    p = np.full(M, P0_M**2)
    for k in range(T):
        if k > 0:
            p = p + Q_M**2
        pred[k] = p
        p = np.where(seen[k], p * R_M**2 / (p + R_M**2), p)
        filt[k] = p
    smooth = filt.copy()
    for k in range(T - 2, -1, -1):
        g = filt[k] / pred[k + 1]
        smooth[k] = filt[k] + g**2 * (smooth[k + 1] - pred[k + 1])
    return filt, smooth


def test_linear_gaussian_bound_equals_kalman_and_rts_covariances():
    seen = _observed_mask()
    info = np.where(seen[..., None, None], np.eye(2) / R_M**2, 0.0)
    F, Q, P0 = np.eye(2), Q_M**2 * np.eye(2), P0_M**2 * np.eye(2)
    filtered, predicted = information_recursion(F, Q, P0, info)
    smoothed = smoothing_recursion(F, filtered, predicted)
    kf_var, rts_var = _scalar_kalman_and_rts(seen)
    np.testing.assert_allclose(filtered, kf_var[..., None, None] * np.eye(2), rtol=1e-12, atol=0)
    np.testing.assert_allclose(smoothed, rts_var[..., None, None] * np.eye(2), rtol=1e-10, atol=0)
    assert np.all(smoothed[..., 0, 0] <= filtered[..., 0, 0] * (1 + 1e-12))


def test_covariance_form_equals_tichavsky_recursion():
    """J_{k+1} = D22 - D21 (J_k + D11)^-1 D12 against the covariance form, constant velocity
    with a full-rank Q, bearing information from three cameras."""
    rng = np.random.default_rng(3)
    dt = 0.01
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    Q = np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), np.eye(2)) * 50.0
    P0 = np.diag([0.05**2, 0.05**2, 4.0, 4.0])
    truth = np.cumsum(0.05 * rng.standard_normal((40, 2, 2)), axis=0)
    cameras = np.array([[10.0, 0.0], [0.0, 10.0], [-8.0, -6.0]])
    visible = rng.random((40, 2, 3)) > 0.3
    sensor = BearingCamera(positions_m=cameras, noise_std_rad=np.full(3, 0.02))
    info = measurement_information(truth, sensor, visible)
    filtered, _ = information_recursion(F, Q, P0, info)
    J = tichavsky_recursion(F, Q, P0, info)
    np.testing.assert_allclose(np.linalg.inv(J), filtered, rtol=1e-7, atol=1e-14)


def test_bearing_information_is_the_fisher_information_of_a_bearing():
    """One camera at the origin, a point at (0, r): dh/dx = -1/r, dh/dy = 0."""
    truth = np.array([[[0.0, 4.0]]])
    camera, noise = np.zeros((1, 2)), np.array([0.01])
    sensor = BearingCamera(positions_m=camera, noise_std_rad=noise)
    info = measurement_information(truth, sensor, np.ones((1, 1, 1), bool))
    np.testing.assert_allclose(info[0, 0], [[1 / (16 * 1e-4), 0.0], [0.0, 0.0]])
    hidden = measurement_information(truth, sensor, np.zeros((1, 1, 1), bool))
    assert np.all(hidden == 0)


@pytest.mark.parametrize("model", ["random_walk", "constant_velocity"])
def test_bound_is_finite_and_grows_through_a_fully_occluded_stretch(model):
    frames = 80
    t = np.arange(frames) * 0.005
    truth = np.stack([-2 + 4 * t, np.sin(t)], axis=-1)[:, None, :]
    cameras = np.array(ring_cameras(5), dtype=object)
    cameras_m = np.array([c["position_m"] for c in cameras], dtype=float)
    visible = np.ones((frames, 1, 5), dtype=bool)
    visible[30:50] = False  # no camera sees the marker
    if model == "random_walk":
        F, Q, P0 = np.eye(2), 0.1**2 * np.eye(2), 0.05**2 * np.eye(2)
    else:
        cv = ConstantVelocity(150.0, 0.005, 10.0)
        F, Q, P0 = cv.transition(), cv.process_covariance(), cv.prior_covariance(0.05)
    noise = np.full(5, math.pi / 180)
    sensor = BearingCamera(positions_m=cameras_m, noise_std_rad=noise)
    filtered, smoothed = sensor_pcrb_series_mm(truth, sensor, visible, F, Q, P0)
    assert np.isfinite(filtered).all() and np.isfinite(smoothed).all()
    hidden = filtered[30:50, 0]
    assert np.all(np.diff(hidden) > 0)
    assert hidden[-1] > 3 * filtered[29, 0]
    assert filtered[55, 0] < hidden[-1]  # recovers once seen again
    assert np.all(smoothed <= filtered * (1 + 1e-9))
    # The smoother sees both ends of the gap: its worst frame is mid-gap, far below the filter's.
    assert 35 <= 25 + np.argmax(smoothed[25:55, 0]) <= 45
    assert smoothed[30:50, 0].max() < 0.8 * hidden.max()


def test_rmse_bound_ignores_frames_without_truth():
    series = np.array([[3.0, np.nan], [4.0, np.nan]])
    bound = rmse_bound_mm(series)
    assert bound[0] == pytest.approx(math.sqrt(12.5)) and np.isnan(bound[1])


def _run_spec(preset="corridor-5-cams", **filter_fields):
    return RunSpec.model_validate(
        {
            "scene": {"preset": preset, "frames": 60},
            "filter": {"particles": 200, **filter_fields},
            "seed": 1,
            "cloud_particles": 0,
        }
    )


def test_every_result_with_truth_carries_the_bound():
    result = run(_run_spec())
    frames, markers = 60, 8
    for name in ("pcrb_rmse_mm", "pcrb_smoothed_rmse_mm"):
        assert result.arrays[name].shape == (frames, markers)
        assert np.isfinite(result.arrays[name]).all()
    rows = result.summary["markers"]
    for m, row in enumerate(rows):
        expected = math.sqrt(np.mean(result.arrays["pcrb_rmse_mm"][:, m] ** 2))
        assert row["pcrb_rmse_mm"] == pytest.approx(expected)
        assert 0 < row["smoothed_pcrb_rmse_mm"] <= row["pcrb_rmse_mm"]
    info = result.summary["pcrb"]
    assert info["motion_model"] == "random_walk" and info["strict_bound"] is False
    assert "reference curve" in info["note"]
    json.dumps(result.to_json(), allow_nan=False)
    again = run(_run_spec())
    np.testing.assert_array_equal(again.arrays["pcrb_rmse_mm"], result.arrays["pcrb_rmse_mm"])


def test_bound_under_constant_velocity_model():
    result = run(_run_spec(motion_model="constant_velocity"))
    assert result.summary["pcrb"]["motion_model"] == "constant_velocity"
    assert all(r["pcrb_rmse_mm"] is not None for r in result.summary["markers"])


def test_recording_without_truth_has_no_bound():
    bearings = [[[0.1, -0.2, None]]] * 5
    spec = RunSpec.model_validate(
        {
            "scene": {
                "cameras": [{"position_m": (-5.0, 0.0)}, {"position_m": (5.0, 0.0)},
                            {"position_m": (0.0, 5.0)}],
                "recording": {"bearings_rad": bearings},
            },
            "filter": {"particles": 50, "prior_mean_m": [(0.0, 0.0)]},
        }
    )
    result = run(spec)
    assert result.summary["pcrb"] is None
    assert result.summary["markers"][0]["pcrb_rmse_mm"] is None
    assert "pcrb_rmse_mm" not in result.arrays


def test_random_walk_motion_is_seeded_and_has_the_given_step():
    offsets = np.array([[0.0, 0.0], [1.0, 0.5]])
    motion = RandomWalkMotion(start_m=(2.0, -1.0), step_std_m=0.2, seed=4)
    walk = random_walk_truth(offsets, motion, 2001)
    np.testing.assert_array_equal(walk, random_walk_truth(offsets, motion, 2001))
    np.testing.assert_allclose(walk[0], offsets + np.array([2.0, -1.0]))
    steps = np.diff(walk, axis=0)
    assert abs(steps.std() / 0.2 - 1) < 0.03
    other = random_walk_truth(offsets, RandomWalkMotion(step_std_m=0.2, seed=5), 2001)
    assert not np.allclose(other - other[0], walk - walk[0])


def _random_walk_spec(seed, particles=500, frames=40, smoother="none"):
    return RunSpec.model_validate(
        {
            "scene": {
                "cameras": ring_cameras(5),
                "body": {"kind": "markers", "offsets_m": [[0, 0], [1, 0], [0, 1], [1, 1]]},
                "motion": {"kind": "random_walk", "step_std_m": 0.1, "seed": seed},
                "frames": frames,
            },
            "filter": {
                "method": "bootstrap",
                "particles": particles,
                "process_noise_m": 0.1,
                "smoother": smoother,
            },
            "seed": seed,
            "cloud_particles": 0,
        }
    )


def test_bootstrap_filter_is_near_optimal_on_its_own_model():
    """Truth = the filter's random walk, 5 cameras all around (the 2-camera hypothesis holds):
    the bootstrap filter's RMSE over 20 seeds is within 1.3x of the PCRB averaged over the
    same truths (measured: 0.96-1.02), and its FFBSi smoother's within 1.3x of the smoothing
    bound (measured: about 0.98)."""
    squared: dict[str, list[np.ndarray]] = {k: [] for k in ("e", "b", "se", "sb")}
    for seed in range(20):
        result = run(_random_walk_spec(seed, smoother="ffbsi"))
        assert result.summary["hypothesis_holds"] and result.summary["pcrb"]["strict_bound"]
        for key, name in [("e", "errors_mm"), ("b", "pcrb_rmse_mm"),
                          ("se", "smoothed_errors_mm"), ("sb", "pcrb_smoothed_rmse_mm")]:
            squared[key].append(np.mean(result.arrays[name] ** 2, axis=0))
    rms = {key: np.sqrt(np.mean(values, axis=0)) for key, values in squared.items()}
    ratio, smoothed_ratio = rms["e"] / rms["b"], rms["se"] / rms["sb"]
    assert np.all(ratio < 1.3), ratio
    assert np.all(ratio > 0.85), ratio  # the bound is not loose: the filter nearly attains it
    assert np.all(smoothed_ratio < 1.3), smoothed_ratio
    assert np.all(smoothed_ratio > 0.85), smoothed_ratio
    assert np.all(rms["sb"] < rms["b"])
