"""Kalman-family filters on the MOCAP scene: filterpy as an oracle, the IEKF's fixed point,
degenerate input, and end-to-end runs."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from filterpy.kalman import (
    ExtendedKalmanFilter,
    KalmanFilter,
    MerweScaledSigmaPoints,
    UnscentedKalmanFilter,
)

from engine import RunSpec, SpecError, run
from engine.filters import FILTERS, FilterHooks, FilterOutput, TrackingProblem
from engine.filters.gaussian import safe_cholesky
from engine.measurement import simulate_capture
from engine.motion_models import MOTION_MODELS, MotionModel, motion_model_of
from engine.run import random_streams
from engine.scene import build_scene
from engine.sensors import BearingCamera
from engine.spec import FilterSpec, SceneSpec

RTOL = 1e-9


def triangulate_weighted(bearings_rad, cameras_m, noise_std_rad):
    """The bearing camera's position fixes as a tuple (points, covariances, valid,
    degenerate)."""
    fixes = BearingCamera(cameras_m, noise_std_rad).position_fixes(bearings_rad)
    return fixes.points_m, fixes.covariances_m2, fixes.valid, fixes.degenerate


def _problem(preset: str, seed: int = 3, **scene: object) -> tuple[TrackingProblem, np.ndarray]:
    built = build_scene(SceneSpec.model_validate({"preset": preset, **scene}))
    capture = simulate_capture(built, random_streams(seed)[0])
    assert built.truth_m is not None
    problem = TrackingProblem.of_bearings(
        bearings_rad=capture.measured,
        cameras_m=built.cameras_m,
        noise_std_rad=built.sensor.noise_std,
        prior_mean_m=built.truth_m[0] + 0.03,
        frame_period_s=built.frame_period_s,
    )
    return problem, built.truth_m


def _run(method: str, problem: TrackingProblem, hooks: FilterHooks | None = None,
         **fields: object) -> FilterOutput:
    spec = FilterSpec.model_validate({"method": method, **fields})
    return FILTERS[method](problem, spec, np.random.default_rng(0), hooks or FilterHooks())


# --- independent per-marker model for filterpy -------------------------------------------------

def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _wrap(np.asarray(a) - np.asarray(b))


def _hx(cameras: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def hx(x: np.ndarray) -> np.ndarray:
        return np.array([math.atan2(x[1] - c[1], x[0] - c[0]) for c in cameras])

    return hx


def _jacobian(cameras: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def jac(x: np.ndarray) -> np.ndarray:
        rows = []
        for c in cameras:
            dx, dy = x[0] - c[0], x[1] - c[1]
            r2 = dx * dx + dy * dy
            rows.append([-dy / r2, dx / r2] + [0.0] * (len(x) - 2))
        return np.array(rows)

    return jac


def _angle_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    ref = sigmas[0]
    return _wrap(ref + Wm @ _wrap(sigmas - ref))


def _prior_state(problem: TrackingProblem, motion: MotionModel, m: int) -> np.ndarray:
    x = np.zeros(motion.state_dim)
    x[:2] = problem.prior_mean_m[m]
    return x


def _restart(f: object, restart: FilterOutput | None, k: int, m: int) -> None:
    """One-step mode: start frame k from our posterior at frame k - 1."""
    if restart is not None:
        f.x = restart.estimates_m[k - 1, m].copy()  # type: ignore[attr-defined]
        f.P = restart.covariances_m2[k - 1, m].copy()  # type: ignore[attr-defined]


def _filterpy_ekf(
    problem: TrackingProblem, spec: FilterSpec, restart: FilterOutput | None = None
) -> tuple[np.ndarray, np.ndarray]:
    frames, markers, _ = problem.shape
    means, covs = np.empty((frames, markers, 2)), np.empty((frames, markers, 2, 2))
    motion = motion_model_of(spec, problem.frame_period_s)
    for m in range(markers):
        f = ExtendedKalmanFilter(dim_x=motion.state_dim, dim_z=problem.shape[2])
        f.x = _prior_state(problem, motion, m)
        f.P, f.F = motion.prior_covariance(spec.prior_std_m), motion.transition()
        f.Q = motion.process_covariance()
        for k in range(frames):
            if k > 0:
                _restart(f, restart, k, m)
                f.predict()
            z = problem.measured[k, m]
            seen = ~np.isnan(z)
            if seen.any():
                cams = problem.sensor.positions_m[seen]
                f.update(z[seen], _jacobian(cams), _hx(cams),
                         R=np.diag(problem.sensor.noise_std[seen] ** 2), residual=_residual)
            means[k, m], covs[k, m] = f.x[:2], f.P[:2, :2]
    return means, covs


def _filterpy_ukf(
    problem: TrackingProblem, spec: FilterSpec, restart: FilterOutput | None = None
) -> tuple[np.ndarray, np.ndarray]:
    frames, markers, _ = problem.shape
    means, covs = np.empty((frames, markers, 2)), np.empty((frames, markers, 2, 2))
    motion = motion_model_of(spec, problem.frame_period_s)
    F = motion.transition()
    for m in range(markers):
        points = MerweScaledSigmaPoints(motion.state_dim, alpha=spec.ukf_alpha,
                                        beta=spec.ukf_beta, kappa=spec.ukf_kappa)
        f = UnscentedKalmanFilter(dim_x=motion.state_dim, dim_z=problem.shape[2], dt=1.0,
                                  hx=_hx(problem.sensor.positions_m), fx=lambda x, dt: F @ x,
                                  points=points, z_mean_fn=_angle_mean, residual_z=_residual)
        f.x = _prior_state(problem, motion, m)
        f.P, f.Q = motion.prior_covariance(spec.prior_std_m), motion.process_covariance()
        f.sigmas_f = points.sigma_points(f.x, f.P)  # frame 0 is updated without a prediction
        for k in range(frames):
            if k > 0:
                _restart(f, restart, k, m)
                f.predict()
            z = problem.measured[k, m]
            seen = ~np.isnan(z)
            if seen.any():
                f.update(z[seen], R=np.diag(problem.sensor.noise_std[seen] ** 2),
                         hx=_hx(problem.sensor.positions_m[seen]))
            means[k, m], covs[k, m] = f.x[:2], f.P[:2, :2]
    return means, covs


def _filterpy_kf(
    problem: TrackingProblem, spec: FilterSpec, restart: FilterOutput | None = None
) -> tuple[np.ndarray, np.ndarray]:
    points, pseudo_covs, valid, _ = triangulate_weighted(
        problem.measured, problem.sensor.positions_m, problem.sensor.noise_std
    )
    frames, markers, _ = problem.shape
    means, covs = np.empty((frames, markers, 2)), np.empty((frames, markers, 2, 2))
    motion = motion_model_of(spec, problem.frame_period_s)
    for m in range(markers):
        f = KalmanFilter(dim_x=motion.state_dim, dim_z=2)
        f.x = _prior_state(problem, motion, m)
        f.P, f.F = motion.prior_covariance(spec.prior_std_m), motion.transition()
        f.Q = motion.process_covariance()
        f.H = np.eye(2, motion.state_dim)
        for k in range(frames):
            if k > 0:
                _restart(f, restart, k, m)
                f.predict()
            if valid[k, m]:
                f.update(points[k, m], R=pseudo_covs[k, m])
            means[k, m], covs[k, m] = f.x[:2], f.P[:2, :2]
    return means, covs


def _relative_gap(ours: FilterOutput, oracle: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
    """max over frames and markers of |x - x_fp| / |x_fp| and ||P - P_fp||_F / ||P_fp||_F."""
    mean, cov = oracle
    mean_gap = np.linalg.norm(ours.estimates_m - mean, axis=-1) / np.linalg.norm(mean, axis=-1)
    cov_gap = np.linalg.norm(ours.covariances_m2 - cov, axis=(-2, -1)) / np.linalg.norm(
        cov, axis=(-2, -1))
    return float(mean_gap.max()), float(cov_gap.max())


ORACLES = {"ekf": _filterpy_ekf, "ukf": _filterpy_ukf, "kf": _filterpy_kf}


@pytest.mark.parametrize("preset", ["seed-cube", "corridor-5-cams"])
@pytest.mark.parametrize(
    ("method", "fields"),
    [
        ("ekf", {}),
        ("ukf", {"ukf_alpha": 0.5, "ukf_beta": 0.0, "ukf_kappa": 1.0}),
        ("ukf", {"ukf_alpha": 0.1}),
        ("kf", {}),
    ],
)
def test_means_and_covariances_equal_filterpy(
    preset: str, method: str, fields: dict[str, float]
) -> None:
    problem, _ = _problem(preset)
    assert np.isnan(problem.measured).any()  # occlusions: some updates skip cameras
    spec = FilterSpec.model_validate({"method": method, **fields})
    ours = _run(method, problem, **fields)
    mean_gap, cov_gap = _relative_gap(ours, ORACLES[method](problem, spec))
    assert mean_gap <= RTOL and cov_gap <= RTOL, (mean_gap, cov_gap)
    assert not ours.degenerate.any()


@pytest.mark.parametrize("preset", ["seed-cube", "corridor-5-cams"])
@pytest.mark.parametrize(
    ("method", "fields"), [("ekf", {}), ("kf", {}), ("ukf", {"ukf_alpha": 0.01})]
)
def test_every_step_equals_filterpy(preset: str, method: str, fields: dict[str, float]) -> None:
    """Each frame's predict + update started from the same posterior."""
    problem, _ = _problem(preset)
    spec = FilterSpec.model_validate({"method": method, **fields})
    ours = _run(method, problem, **fields)
    mean_gap, cov_gap = _relative_gap(ours, ORACLES[method](problem, spec, restart=ours))
    assert mean_gap <= RTOL and cov_gap <= RTOL, (mean_gap, cov_gap)


def test_default_ukf_equals_filterpy_within_its_rounding() -> None:
    """With alpha = 1e-3 the weights are ~ -1e6 and 2.5e5: float64 rounding alone moves a step's
    result by ~1e-9 m. Measured by perturbing filterpy's own inputs by 1 ulp, that floor is above
    1e-9 relative near the origin; our result must lie within it."""
    problem, _ = _problem("seed-cube")
    spec = FilterSpec(method="ukf")
    ours = _run("ukf", problem)
    oracle = _filterpy_ukf(problem, spec, restart=ours)
    floor = 0.0
    for ulps in (1, -1, 2):
        nudged = FilterOutput(ours.estimates_m * (1 + ulps * 2.2e-16),
                              ours.covariances_m2 * (1 + ulps * 2.2e-16),
                              ours.ess, ours.resampled, ours.degenerate)
        floor = max(floor, *_relative_gap(FilterOutput(*oracle, ours.ess, ours.resampled,
                                                       ours.degenerate),
                                          _filterpy_ukf(problem, spec, restart=nudged)))
    mean_gap, cov_gap = _relative_gap(ours, oracle)
    assert max(mean_gap, cov_gap) <= max(RTOL, 3 * floor), (mean_gap, cov_gap, floor)
    assert floor < 1e-7


@pytest.mark.skipif("constant_velocity" not in MOTION_MODELS, reason="no constant velocity")
@pytest.mark.parametrize(("method", "fields"), [
    ("ekf", {}), ("kf", {}), ("ukf", {"ukf_alpha": 0.5, "ukf_beta": 2.0, "ukf_kappa": 0.0}),
])
def test_constant_velocity_equals_filterpy(method: str, fields: dict[str, float]) -> None:
    """A 4-D state (position, velocity) from the motion model's F, Q, P0."""
    problem, _ = _problem("corridor-5-cams")
    spec = FilterSpec.model_validate({"method": method, "motion_model": "constant_velocity",
                                      **fields})
    assert motion_model_of(spec, problem.frame_period_s).state_dim == 4
    ours = FILTERS[method](problem, spec, np.random.default_rng(0), FilterHooks())
    mean_gap, cov_gap = _relative_gap(ours, ORACLES[method](problem, spec))
    assert mean_gap <= RTOL and cov_gap <= RTOL, (mean_gap, cov_gap)


def test_the_oracle_comparison_discriminates() -> None:
    """A different sigma-point spread or a non-wrapped residual is far outside the tolerance."""
    problem, _ = _problem("seed-cube")
    spec = FilterSpec(method="ukf")
    oracle = _filterpy_ukf(problem, spec)
    other = _run("ukf", problem, ukf_alpha=0.5)
    assert min(_relative_gap(other, oracle)) > 1e3 * RTOL
    ekf_gap = _relative_gap(_run("ekf", problem), oracle)
    assert max(ekf_gap) > 1e3 * RTOL


def test_bearings_across_pi_are_wrapped() -> None:
    """A camera looking along the -x axis sees bearings near +-pi; both filters stay on track."""
    frames = 40
    truth = np.stack([np.full(frames, -5.0), 0.02 * np.arange(frames) - 0.4], axis=1)[:, None]
    cameras = np.array([[5.0, 0.0], [-5.0, 8.0], [-12.0, -6.0]])
    rng = np.random.default_rng(1)
    sigma = math.pi / 180
    z = np.arctan2(truth[..., 1, None] - cameras[:, 1], truth[..., 0, None] - cameras[:, 0])
    z = _wrap(z + sigma * rng.standard_normal(z.shape))
    assert (z[:, 0, 0] > 3.0).any() and (z[:, 0, 0] < -3.0).any()
    problem = TrackingProblem.of_bearings(z, cameras, np.full(3, sigma), truth[0], 1 / 200)
    for method in ["ekf", "iekf", "ukf", "kf"]:
        out = _run(method, problem, process_noise_m=0.05)
        error = np.linalg.norm(out.estimates_m - truth, axis=-1)
        assert error.max() < 0.3, method
    spec = FilterSpec(method="ukf", process_noise_m=0.05)
    assert max(_relative_gap(_run("ukf", problem, process_noise_m=0.05),
                             _filterpy_ukf(problem, spec))) <= RTOL


# --- the iterated EKF ------------------------------------------------------------------------

def test_iekf_with_one_iteration_is_the_ekf() -> None:
    problem, _ = _problem("corridor-5-cams")
    ekf = _run("ekf", problem)
    iekf = _run("iekf", problem, iekf_iterations=1)
    np.testing.assert_array_equal(ekf.estimates_m, iekf.estimates_m)
    np.testing.assert_array_equal(ekf.covariances_m2, iekf.covariances_m2)


def _map_gradient(x: np.ndarray, prior: np.ndarray, P0: np.ndarray, z: np.ndarray,
                  cameras: np.ndarray, sigma: float) -> np.ndarray:
    """Gradient of 1/2 |x - prior|²_P0⁻¹ + 1/2 sum wrap(z - h(x))² / sigma²."""
    residual = _residual(z, _hx(cameras)(x))
    return np.linalg.solve(P0, x - prior) - _jacobian(cameras)(x).T @ residual / sigma**2


def test_iekf_converges_to_the_map_estimate_where_the_ekf_does_not() -> None:
    cameras = np.array([[3.0, 0.0], [0.0, 3.0], [-2.5, -2.0]])
    truth = np.array([1.2, 0.8])
    sigma = 0.01
    z = np.arctan2(truth[1] - cameras[:, 1], truth[0] - cameras[:, 0])
    prior = np.array([[0.0, 0.0]])
    problem = TrackingProblem.of_bearings(z[None, None], cameras, np.full(3, sigma), prior, 1 / 200)
    P0 = 1.0 * np.eye(2)
    iekf = _run("iekf", problem, prior_std_m=1.0, iekf_iterations=50, iekf_tolerance_m=1e-13)
    ekf = _run("ekf", problem, prior_std_m=1.0)
    grad_iekf = _map_gradient(iekf.estimates_m[0, 0], prior[0], P0, z, cameras, sigma)
    grad_ekf = _map_gradient(ekf.estimates_m[0, 0], prior[0], P0, z, cameras, sigma)
    scale = np.linalg.norm(_jacobian(cameras)(truth)) / sigma**2  # gradient per metre
    assert np.linalg.norm(grad_iekf) < 1e-6 * scale
    assert np.linalg.norm(grad_ekf) > 1e-2 * scale
    assert np.linalg.norm(iekf.estimates_m[0, 0] - truth) < 0.05
    assert np.linalg.norm(ekf.estimates_m[0, 0] - truth) > 0.1


# --- degenerate input ------------------------------------------------------------------------

METHODS = ["kf", "ekf", "iekf", "ukf"]


@pytest.mark.parametrize("method", METHODS)
def test_singular_innovation_is_flagged_and_finite(method: str) -> None:
    """Noise-free bearings from two cameras on one line through the marker: S (or the
    triangulation) is singular."""
    frames = 5
    cameras = np.array([[-10.0, 0.0], [-20.0, 0.0]])
    z = np.zeros((frames, 1, 2))
    problem = TrackingProblem.of_bearings(z, cameras, np.zeros(2), np.array([[0.0, 0.0]]), 1 / 200)
    out = _run(method, problem)
    assert out.degenerate.all()
    for array in (out.estimates_m, out.covariances_m2, out.ess):
        assert np.isfinite(array).all()


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_a_camera_on_top_of_the_marker_is_left_out_and_flagged(method: str) -> None:
    cameras = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    truth = np.array([[0.0, 0.0]])
    z = np.array([[[0.7, math.pi, -math.pi / 2]]])  # camera 1's "bearing" is meaningless
    problem = TrackingProblem.of_bearings(z, cameras, np.full(3, 0.01), truth, 1 / 200)
    out = _run(method, problem, prior_std_m=0.01)
    assert out.degenerate[0, 0]
    assert np.isfinite(out.estimates_m).all() and np.isfinite(out.covariances_m2).all()
    assert np.linalg.norm(out.estimates_m[0, 0]) < 0.01


def test_kf_triangulation_on_a_camera_is_flagged() -> None:
    cameras = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    z = np.array([[[0.7, math.pi, -math.pi / 2]]])
    points, covs, valid, degenerate = triangulate_weighted(z, cameras, np.full(3, 0.01))
    assert valid[0, 0] and degenerate[0, 0]
    assert np.linalg.norm(points[0, 0]) < 1e-9 and np.isfinite(covs).all()


@pytest.mark.parametrize("method", METHODS)
def test_long_occlusion_predicts_exactly_and_recovers(method: str) -> None:
    problem, truth = _problem("seed-cube", seed=5)
    bearings = problem.measured.copy()
    bearings[40:120] = np.nan  # every camera blind to every marker for 80 frames
    blind = TrackingProblem(problem.sensor, bearings, problem.prior_mean_m,
                            problem.frame_period_s)
    out = _run(method, blind)
    assert np.isfinite(out.estimates_m).all() and np.isfinite(out.covariances_m2).all()
    assert not out.degenerate.any()
    q2 = 0.1**2
    growth = np.diff(out.covariances_m2[39:120], axis=0)
    np.testing.assert_allclose(growth, np.broadcast_to(q2 * np.eye(2), growth.shape), atol=1e-12)
    np.testing.assert_array_equal(out.estimates_m[40:120], np.broadcast_to(
        out.estimates_m[39], out.estimates_m[40:120].shape))
    error = np.linalg.norm(out.estimates_m - truth, axis=-1)
    assert np.median(error[160:]) < 0.5  # reacquired after the gap


def test_safe_cholesky_repairs_an_indefinite_matrix() -> None:
    P = np.array([[[1.0, 0.0], [0.0, 4.0]], [[1.0, 2.0], [2.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]])
    L, repaired = safe_cholesky(P)
    assert repaired.tolist() == [False, True, True]
    assert np.isfinite(L).all()
    np.testing.assert_allclose(L[0] @ L[0].T, P[0])


def test_triangulation_covariance_matches_monte_carlo() -> None:
    cameras = np.array([[15.0, 0.0], [0.0, 15.0], [-12.0, -9.0]])
    truth = np.array([1.0, -2.0])
    sigma = math.pi / 180
    rng = np.random.default_rng(7)
    clean = np.arctan2(truth[1] - cameras[:, 1], truth[0] - cameras[:, 0])
    exact, _, valid, _ = triangulate_weighted(clean[None, None], cameras, np.full(3, sigma))
    np.testing.assert_allclose(exact[0, 0], truth, atol=1e-12)
    z = clean + sigma * rng.standard_normal((4000, 1, 3))
    points, covs, valid, _ = triangulate_weighted(z, cameras, np.full(3, sigma))
    assert valid.all()
    empirical = np.cov(points[:, 0].T)
    np.testing.assert_allclose(covs.mean(axis=0)[0], empirical, rtol=0.1)


# --- end to end --------------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_run_end_to_end_is_reproducible_and_reports_posterior_mass(method: str) -> None:
    spec = RunSpec.model_validate({
        "scene": {"preset": "corridor-5-cams", "frames": 60},
        "filter": {"method": method, "gaussian_samples": 300},
        "seed": 4,
    })
    first, second = run(spec), run(spec)
    np.testing.assert_array_equal(first.arrays["estimates_m"], second.arrays["estimates_m"])
    np.testing.assert_array_equal(first.arrays["posterior_mass"], second.arrays["posterior_mass"])
    for marker in first.summary["markers"]:
        assert 0 < marker["mean_error_mm"] < 1000
        assert marker["mean_ess"] == 300
        assert 0 <= marker["posterior_mass_within_100mm"] <= 1
    assert first.arrays["cloud_m"].shape[1:] == (200, 8, 2)
    assert np.isfinite(first.arrays["cloud_m"]).all()


def test_path_through_a_camera_stays_finite() -> None:
    """The marker passes exactly over camera 1 at frame 10: that bearing is undefined."""
    scene = {
        "cameras": [{"position_m": (0.0, 0.0)}, {"position_m": (0.0, 6.0)},
                    {"position_m": (6.0, 6.0)}],
        "body": {"kind": "markers", "offsets_m": [(0.0, 0.0)]},
        "motion": {"kind": "line", "start_m": (-1.0, 0.0), "end_m": (1.0, 0.0)},
        "frames": 21,
    }
    for method in METHODS:
        result = run(RunSpec.model_validate({"scene": scene, "filter": {"method": method}}))
        assert {"frame": 10, "marker": 1, "camera": 1} in result.summary["undefined_bearings"]
        assert np.isfinite(result.arrays["estimates_m"]).all()
        assert result.summary["markers"][0]["mean_error_mm"] < 200


def test_grid_is_rejected_on_a_mocap_scene() -> None:
    spec = RunSpec.model_validate({"scene": {"preset": "seed-cube", "frames": 5},
                                   "filter": {"method": "grid"}})
    with pytest.raises(SpecError, match="one-dimensional") as caught:
        run(spec)
    assert caught.value.field == "filter.method"


def test_bad_ukf_kappa_is_a_spec_error() -> None:
    from engine.filters.unscented import merwe_weights

    with pytest.raises(SpecError, match="kappa"):
        merwe_weights(2, 1.0, 2.0, -2.0)
    with pytest.raises(ValueError, match="ukf_kappa"):
        FilterSpec(method="ukf", ukf_kappa=-1.5)
