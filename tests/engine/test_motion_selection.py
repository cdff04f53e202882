"""Empirical-Bayes motion selection (``engine.motion_selection``) and ``filter.motion_noise``.

Oracles: the prediction-error decomposition against the joint Gaussian density of every
measurement of a linear scene; the stacked evaluator filters against the engine's own EKF and
KF; the selection recovering the noise level of data simulated from a known constant-velocity
model (within one grid step), and choosing the random walk on a random-walk truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.methods import CAPABILITIES
from engine.motion_models import OrnsteinUhlenbeck, motion_model_of
from engine.motion_selection import (
    CV_ACCELERATIONS_M_S2,
    LEVEL_FIELDS,
    OU_TIME_CONSTANTS_S,
    OU_VELOCITY_STDS_M_S,
    SELECTABLE_MODELS,
    Candidate,
    candidates,
    information_update,
    select_motion,
    stacked_filter,
)
from engine.run import run
from engine.scene import build_scene
from engine.spec import (
    METHOD_FIELDS,
    RANDOM_WALK_SPEED_3D_M_S,
    SELECTED_3D_METHODS,
    FilterSpec,
    RunSpec,
    SceneSpec,
)
from tests.engine.test_kalman_3d import _linear_problem

DT = 0.01


def _joint_log_density(problem: TrackingProblem, spec: FilterSpec) -> float:
    """log p(all observed measurement rows) of one marker at a time under the spec's linear
    model, from the joint Gaussian of the stacked states (Cov(x_i, x_j) = F^(i-j) Cov(x_j)),
    summed over markers: no filter involved."""
    model = motion_model_of(spec, problem.frame_period_s, 3)
    F, Q = model.transition(), model.process_covariance()
    P0 = model.prior_covariance(spec.prior_std_m)
    frames, markers, cameras = problem.shape
    n = F.shape[0]
    cov = [P0]
    for _ in range(1, frames):
        cov.append(F @ cov[-1] @ F.T + Q)
    joint = np.zeros((frames * n, frames * n))
    for i in range(frames):
        for j in range(i + 1):
            block = np.linalg.matrix_power(F, i - j) @ cov[j]
            joint[i * n:(i + 1) * n, j * n:(j + 1) * n] = block
            joint[j * n:(j + 1) * n, i * n:(i + 1) * n] = block.T
    sigma = problem.sensor.noise_std
    total = 0.0
    for m in range(markers):
        rows, mean, noise = [], [], []
        for k in range(frames):
            for c in range(cameras):
                if not np.isnan(problem.measured[k, m, c]).any():
                    rows += [k * n + d for d in range(3)]
                    mean += list(problem.prior_mean_m[m])
                    noise += [sigma[c] ** 2] * 3
        values = np.concatenate([problem.measured[k, m, c] for k in range(frames)
                                 for c in range(cameras)
                                 if not np.isnan(problem.measured[k, m, c]).any()])
        S = joint[np.ix_(rows, rows)] + np.diag(noise)
        r = values - np.asarray(mean)
        total += -0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(S)[1]
                         + len(r) * math.log(2 * math.pi))
    return total


@pytest.mark.parametrize("fields", [
    {"motion_model": "random_walk", "process_noise_m": 0.03},
    {"motion_model": "constant_velocity", "accel_noise_m_s2": 40.0,
     "prior_velocity_std_m_s": 0.5},
    {"motion_model": "ornstein_uhlenbeck", "velocity_std_m_s": 0.8,
     "velocity_time_constant_s": 0.05},
])
def test_the_prediction_error_decomposition_is_the_joint_gaussian_density(fields):
    problem = _linear_problem(seed=3, frames=12, markers=2)
    spec = FilterSpec.model_validate({"method": "ekf", **fields})
    model = motion_model_of(spec, problem.frame_period_s, 3)
    evaluated = stacked_filter(problem, [model], spec.prior_std_m, "ekf").log_likelihood
    assert evaluated.sum() == pytest.approx(_joint_log_density(problem, spec), rel=1e-9)


def test_the_fixes_evaluator_ranks_as_the_measurements_do_on_a_linear_sensor():
    """A linear sensor's fix (the precision-weighted mean) is sufficient for the position: the
    kf evaluator's log-likelihood differs from the measurements' by a constant of the data."""
    problem = _linear_problem(seed=5, frames=40, markers=3)
    spec = FilterSpec.model_validate({"method": "ekf"})
    options = [Candidate("random_walk", s) for s in (0.01, 0.03, 0.1)] + [
        Candidate("constant_velocity", a) for a in (3.0, 30.0)]
    ekf = select_motion(problem, spec, options, "ekf").log_likelihood
    kf = select_motion(problem, spec, options, "kf").log_likelihood
    np.testing.assert_allclose(ekf - ekf[0], kf - kf[0], rtol=1e-8, atol=1e-8)


def test_the_information_form_update_is_the_kalman_update():
    rng = np.random.default_rng(0)
    n, rows, d = 5, 4, 6
    A = rng.standard_normal((n, d, d))
    P = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(d)
    H = rng.standard_normal((n, rows, d))
    variance = rng.uniform(0.5, 2.0, (n, rows))
    used = rng.random((n, rows)) < 0.7
    used[0] = False  # a marker nobody saw keeps its prediction
    H = np.where(used[..., None], H, 0.0)
    v = np.where(used, rng.standard_normal((n, rows)), 0.0)
    x = rng.standard_normal((n, d))
    x_new, P_new, log_density = information_update(x, P, H, v, np.where(used, 1 / variance, 0))
    for i in range(n):
        keep = used[i]
        Hi, Ri = H[i][keep], np.diag(variance[i][keep])
        S = Hi @ P[i] @ Hi.T + Ri
        K = P[i] @ Hi.T @ np.linalg.inv(S)
        np.testing.assert_allclose(x_new[i], x[i] + K @ v[i][keep], atol=1e-10)
        np.testing.assert_allclose(P_new[i], P[i] - K @ S @ K.T, atol=1e-10)
        expected = 0.0 if not keep.any() else -0.5 * (
            v[i][keep] @ np.linalg.solve(S, v[i][keep]) + np.linalg.slogdet(S)[1]
            + keep.sum() * math.log(2 * math.pi))
        assert log_density[i] == pytest.approx(expected, abs=1e-9)


def _lab_problem(truth: np.ndarray, seed: int) -> TrackingProblem:
    """Pixel centroids of ``truth`` ``(T, M, 3)`` in lab-8-cams' cameras (0.3 px noise)."""
    sensor = build_scene(SceneSpec.model_validate({"preset": "lab-8-cams"})).sensor
    rng = np.random.default_rng(seed)
    pixels = sensor.project(truth) + 0.3 * rng.standard_normal((*truth.shape[:2],
                                                                 sensor.cameras, 2))
    measured = np.where(sensor.visible(truth)[..., None], pixels, np.nan)
    return TrackingProblem(sensor, measured, truth[0], DT)


def _constant_velocity_truth(accel: float, frames: int, markers: int, seed: int) -> np.ndarray:
    """Exactly the filter's model: piecewise-constant white acceleration N(0, accel^2 I)."""
    rng = np.random.default_rng(seed)
    a = accel * rng.standard_normal((frames, markers, 3))
    v = np.cumsum(a * DT, axis=0) - a * DT
    start = np.array([0.0, 0.0, 0.9]) + 0.3 * rng.standard_normal((markers, 3))
    steps = v * DT + a * DT**2 / 2
    steps[0] = 0.0
    return start + np.cumsum(steps, axis=0)


@pytest.mark.parametrize("evaluator", ["kf", "ekf"])
@pytest.mark.parametrize("accel", [4.0, 40.0])
def test_the_selection_recovers_a_constant_velocity_noise_level(evaluator, accel):
    truth = _constant_velocity_truth(accel, 200, 6, seed=int(accel))
    problem = _lab_problem(truth, seed=1)
    # The truth starts at rest: a prior velocity std of 0.5 m/s holds it as the
    # Ornstein-Uhlenbeck candidates' stationary priors do (the default 10 m/s is the Occam
    # penalty of a diffuse start, which a slowly reverting OU velocity would win on)
    spec = FilterSpec.model_validate({"method": "ekf", "prior_velocity_std_m_s": 0.5})
    selection = select_motion(problem, spec, evaluator=evaluator)
    chosen = selection.candidates[selection.chosen]
    grid_step = math.log(CV_ACCELERATIONS_M_S2[1] / CV_ACCELERATIONS_M_S2[0])
    assert chosen.motion_model == "constant_velocity"
    assert abs(math.log(chosen.level / accel)) <= grid_step
    assert selection.spec.motion_model == "constant_velocity"
    assert selection.spec.accel_noise_m_s2 == chosen.level
    assert not selection.at_grid_edge()


def test_the_selection_chooses_the_random_walk_on_a_random_walk_truth():
    rng = np.random.default_rng(7)
    step = 0.012  # m per frame
    truth = np.array([0.0, 0.0, 0.9]) + np.cumsum(step * rng.standard_normal((200, 5, 3)), 0)
    problem = _lab_problem(truth, seed=2)
    selection = select_motion(problem, FilterSpec.model_validate({"method": "ekf"}))
    chosen = selection.candidates[selection.chosen]
    assert chosen.motion_model == "random_walk"
    assert abs(math.log(chosen.level / step)) <= math.log(2.0) / 2
    assert selection.spec.process_noise_m == chosen.level


@pytest.mark.parametrize("method", ["ekf", "kf"])
def test_the_stacked_evaluator_runs_the_engines_filter(method):
    """The evaluator's filter under one candidate is the method itself (the EKF in
    information form: the same update to rounding)."""
    truth = _constant_velocity_truth(10.0, 60, 3, seed=4)
    problem = _lab_problem(truth, seed=3)
    spec = FilterSpec.model_validate({"method": method, "motion_model": "constant_velocity",
                                      "accel_noise_m_s2": 10.0})
    model = motion_model_of(spec, DT, 3)
    stacked = stacked_filter(problem, [model, model], spec.prior_std_m, method)
    engine = FILTERS[method](problem, spec, np.random.default_rng(0), FilterHooks())
    for copy in stacked.estimates_m:
        np.testing.assert_allclose(copy, engine.estimates_m, atol=1e-9)


def test_candidates_are_log_grids_of_the_three_models():
    options = candidates(0.02)
    walks = [c.level for c in options if c.motion_model == "random_walk"]
    accels = [c.level for c in options if c.motion_model == "constant_velocity"]
    assert walks[0] == pytest.approx(0.25 * 2.0 * 0.02) and walks[-1] == pytest.approx(0.64)
    assert accels[0] == 1.0 and accels[-1] == pytest.approx(300.0)
    assert np.allclose(np.diff(np.log(walks)), np.log(2) / 2)
    assert np.allclose(np.diff(np.log(accels)), np.log(300) / 12)
    ou = [c for c in options if c.motion_model == "ornstein_uhlenbeck"]
    assert len(ou) == len(OU_TIME_CONSTANTS_S) * len(OU_VELOCITY_STDS_M_S)
    for tau in OU_TIME_CONSTANTS_S:
        levels = [c.level for c in ou if c.time_constant_s == tau]
        assert levels[0] == pytest.approx(0.1) and levels[-1] == pytest.approx(10.0)
        assert np.allclose(np.diff(np.log(levels)), np.log(100) / 8)
    spec = FilterSpec.model_validate({"method": "ekf", **ou[0].fields()})
    assert (spec.motion_model, spec.velocity_std_m_s, spec.velocity_time_constant_s) == (
        "ornstein_uhlenbeck", ou[0].level, ou[0].time_constant_s)


def _ou_truth(sigma: float, tau: float, frames: int, markers: int, seed: int) -> np.ndarray:
    """Exactly the Ornstein-Uhlenbeck model's draws (its own propagate), stationary start."""
    model = OrnsteinUhlenbeck(sigma, tau, DT, dimension=3)
    rng = np.random.default_rng(seed)
    start = np.array([0.0, 0.0, 0.9]) + 0.3 * rng.standard_normal((markers, 3))
    state = model.sample_prior(start, 0.0, 1, rng)
    positions = [state[0, :, :3].copy()]
    for _ in range(frames - 1):
        state = model.propagate(state, rng)
        positions.append(state[0, :, :3].copy())
    return np.stack(positions)


def test_the_selection_recovers_an_ornstein_uhlenbeck_velocity():
    """A mean-reverting truth (tau = 0.1 s, 1 m/s) over 30 time constants: the OU family at
    that time constant, its level within one grid step, beats both other models."""
    truth = _ou_truth(1.0, 0.1, 300, 6, seed=11)
    problem = _lab_problem(truth, seed=4)
    selection = select_motion(problem, FilterSpec.model_validate({"method": "ekf"}))
    chosen = selection.candidates[selection.chosen]
    assert chosen.motion_model == "ornstein_uhlenbeck"
    assert chosen.time_constant_s == 0.1
    grid_step = math.log(OU_VELOCITY_STDS_M_S[1] / OU_VELOCITY_STDS_M_S[0])
    assert abs(math.log(chosen.level)) <= grid_step
    assert selection.spec.velocity_time_constant_s == 0.1
    assert selection.info()["time_constant_s"] == 0.1


def test_the_stacked_evaluator_runs_the_ornstein_uhlenbeck_filter():
    truth = _ou_truth(1.0, 0.3, 60, 3, seed=5)
    problem = _lab_problem(truth, seed=6)
    spec = FilterSpec.model_validate({"method": "kf", "motion_model": "ornstein_uhlenbeck",
                                      "velocity_std_m_s": 1.0, "velocity_time_constant_s": 0.3})
    model = motion_model_of(spec, DT, 3)
    stacked = stacked_filter(problem, [model], spec.prior_std_m, "kf")
    engine = FILTERS["kf"](problem, spec, np.random.default_rng(0), FilterHooks())
    np.testing.assert_allclose(stacked.estimates_m[0], engine.estimates_m, atol=1e-9)


# -- filter.motion_noise ------------------------------------------------------------------------

SCENE_3D = {"preset": "lab-8-cams", "frames": 40}


def _errors(filter_fields):
    with pytest.raises(ValidationError) as caught:
        RunSpec.model_validate({"scene": SCENE_3D, "filter": filter_fields})
    return caught.value.errors()


@pytest.mark.parametrize("field,value", [("motion_model", "random_walk"),
                                         ("process_noise_m", 0.01),
                                         ("accel_noise_m_s2", 10.0),
                                         ("velocity_std_m_s", 1.0),
                                         ("velocity_time_constant_s", 0.3)])
def test_selected_refuses_the_fields_it_selects(field, value):
    (error,) = _errors({"method": "ukf", "motion_noise": "selected", field: value})
    spec_error = error["ctx"]["error"]
    assert spec_error.field == f"filter.{field}"
    assert "motion_noise 'selected' chooses" in spec_error.message


def test_motion_noise_values_and_methods():
    (error,) = _errors({"method": "ekf", "motion_noise": "auto"})
    assert error["loc"][-1] == "motion_noise" and error["type"] == "literal_error"
    (error,) = _errors({"method": "rigid", "motion_noise": "selected"})
    assert error["type"] == "not_used_by_method" and error["loc"][-1] == "motion_noise"
    (error,) = _errors({"method": "triangulate", "motion_noise": "selected"})
    assert error["type"] == "not_used_by_method" and error["loc"][-1] == "motion_noise"
    # The particle methods' 3D default is the selection (among random walks only); a motion
    # field given means fixed.
    for method in ("bootstrap", "sis", "regularized"):
        spec = RunSpec.model_validate({"scene": SCENE_3D, "filter": {"method": method}})
        assert spec.filter.motion_noise == "selected", method
        assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec
        given = RunSpec.model_validate(
            {"scene": SCENE_3D, "filter": {"method": method, "process_noise_m": 0.02}})
        assert (given.filter.motion_noise, given.filter.process_noise_m) == ("fixed", 0.02)
    chosen = RunSpec.model_validate({"scene": SCENE_3D, "filter": {
        "method": "iekf", "motion_noise": "selected", "prior_velocity_std_m_s": 2.0}})
    assert RunSpec.model_validate(chosen.model_dump(mode="json")) == chosen
    dumped = chosen.model_dump(mode="json")["filter"]
    assert not set(dumped) & {"velocity_std_m_s", "velocity_time_constant_s"}  # it selects them


@pytest.mark.parametrize("method", ["kf", "ekf", "iekf", "ukf"])
def test_the_3d_kalman_default_is_selected_but_for_the_iekf(method):
    """The decision rule (README, 3D capture), per method: on gait-lab the selected iekf + rts
    is 1.48x the fixed random walk's ERM, so a 3D iekf spec with no motion field is the fixed
    random walk; kf, ekf and ukf select."""
    spec = RunSpec.model_validate({"scene": SCENE_3D, "filter": {"method": method}}).filter
    assert (method in SELECTED_3D_METHODS) == (method != "iekf")
    if method == "iekf":
        assert (spec.motion_noise, spec.motion_model) == ("fixed", "random_walk")
        assert spec.process_noise_m == pytest.approx(RANDOM_WALK_SPEED_3D_M_S * DT)
    else:
        assert spec.motion_noise == "selected"


def test_every_method_selected_by_default_in_3d_is_a_per_marker_method():
    for method in SELECTED_3D_METHODS:
        assert CAPABILITIES[method].kind_in(3) in ("particle", "gaussian"), method
        assert method != "rigid"
        assert "motion_noise" in METHOD_FIELDS[method]


def test_3d_ornstein_uhlenbeck_fields_alone_choose_it():
    def motion(**fields):
        f = RunSpec.model_validate({"scene": SCENE_3D, "filter": {"method": "ukf",
                                                                   **fields}}).filter
        return f.motion_model, f.velocity_std_m_s, f.velocity_time_constant_s

    assert motion(velocity_std_m_s=0.5) == ("ornstein_uhlenbeck", 0.5, 0.3)
    assert motion(velocity_time_constant_s=2.0) == ("ornstein_uhlenbeck", 1.0, 2.0)
    assert motion(velocity_std_m_s=0.5, accel_noise_m_s2=10.0)[0] == "random_walk"  # ambiguous


def test_a_run_reports_the_selection_and_runs_under_it():
    result = run(RunSpec.model_validate({"scene": SCENE_3D, "filter": {
        "method": "ekf", "motion_noise": "selected"}}))
    info = result.run_summary.motion_selection
    assert info is not None
    best = max(info.candidates, key=lambda c: c.log_likelihood)
    assert (info.motion_model, info.level, info.time_constant_s) == (
        best.motion_model, best.level, best.time_constant_s)
    assert len(info.candidates) == len(candidates(DT))
    assert {c.motion_model for c in info.candidates} == set(LEVEL_FIELDS)  # all three reported
    assert all((c.time_constant_s is None) == (c.motion_model != "ornstein_uhlenbeck")
               for c in info.candidates)
    assert result.run_summary.pcrb is not None
    assert result.run_summary.pcrb.motion_model == info.motion_model  # the bound's model
    chosen = {"motion_model": info.motion_model, info.level_field: info.level,
              "motion_noise": "fixed"}
    if info.time_constant_s is not None:
        chosen["velocity_time_constant_s"] = info.time_constant_s
    fixed = run(RunSpec.model_validate({"scene": SCENE_3D, "filter": {"method": "ekf",
                                                                      **chosen}}))
    assert fixed.run_summary.motion_selection is None
    np.testing.assert_array_equal(fixed.arrays["estimates_m"], result.arrays["estimates_m"])
    np.testing.assert_array_equal(fixed.arrays["pcrb_rmse_mm"], result.arrays["pcrb_rmse_mm"])


def test_the_selection_stops_when_asked():
    from engine.errors import Cancelled

    problem = _linear_problem(seed=1, frames=20, markers=2)
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) >= 3

    with pytest.raises(Cancelled, match="selecting the motion model, at frame 3"):
        select_motion(problem, FilterSpec.model_validate({"method": "ekf"}), should_stop=stop)


def test_a_particle_method_chooses_among_random_walks_only():
    """The particle filters' selection (their 3D default) considers random walks only
    (``SELECTABLE_MODELS``): a constant-velocity truth, which the Kalman family's selection
    models as constant velocity, gives them the random walk of greatest likelihood."""
    problem = _lab_problem(_constant_velocity_truth(20.0, 60, 2, seed=3), seed=3)
    bootstrap = FilterSpec(method="bootstrap", motion_noise="selected")
    chosen = select_motion(problem, bootstrap)
    assert {c.motion_model for c in chosen.candidates} == {"random_walk"}
    assert chosen.spec.motion_model == "random_walk"
    walks = candidates(problem.frame_period_s, SELECTABLE_MODELS["particle"])
    assert [c.level for c in chosen.candidates] == [c.level for c in walks]
    everything = select_motion(problem, FilterSpec(method="ekf", motion_noise="selected"))
    assert len(everything.candidates) > len(chosen.candidates)
