"""The UNGM experiment: the model, the scalar EKF/UKF against filterpy, reproducibility, the
table and the CLI."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from engine.filters.scalar import ScalarEstimates, ScalarModel, scalar_ekf, scalar_ukf
from engine.run import random_streams
from engine.ungm import (
    METHODS,
    UNGM_PARAMS,
    add_ungm_parser,
    run_ungm,
    simulate_ungm,
    ungm_measurement,
    ungm_measurement_slope,
    ungm_model,
    ungm_transition,
    ungm_transition_slope,
)

RTOL = 1e-9


def _data(params: str, seed: int = 0) -> tuple[ScalarModel, np.ndarray, np.ndarray]:
    model = ungm_model(UNGM_PARAMS[params])
    truth, observations = simulate_ungm(model, 100, random_streams(seed)[0])
    return model, truth, observations


def test_model_equations_and_slopes() -> None:
    x = np.array([-7.0, -0.3, 0.0, 0.4, 12.0])
    k = 3
    np.testing.assert_allclose(
        ungm_transition(x, k), 0.5 * x + 25 * x / (1 + x**2) + 8 * math.cos(1.2 * 2)
    )
    np.testing.assert_allclose(ungm_measurement(x), x**2 / 20)
    h = 1e-6
    np.testing.assert_allclose(ungm_transition_slope(x, k),
                               (ungm_transition(x + h, k) - ungm_transition(x - h, k)) / (2 * h),
                               rtol=1e-7)
    np.testing.assert_allclose(ungm_measurement_slope(x),
                               (ungm_measurement(x + h) - ungm_measurement(x - h)) / (2 * h),
                               rtol=1e-6, atol=1e-9)


def test_parameter_sets() -> None:
    classic, thesis = UNGM_PARAMS["classic"], UNGM_PARAMS["thesis"]
    assert classic.process_std**2 == pytest.approx(10) and classic.noise_std == 1
    assert thesis.process_std == 0.003 and thesis.noise_std == 1
    for p in (classic, thesis):
        assert p.prior_mean == 0 and p.prior_std**2 == pytest.approx(5) and p.steps == 100


def _filterpy_ekf(model: ScalarModel, ys: np.ndarray,
                  restart: ScalarEstimates | None = None) -> np.ndarray:
    f = ExtendedKalmanFilter(dim_x=1, dim_z=1)
    f.x = np.array([model.prior_mean])
    f.P = np.array([[model.prior_std**2]])
    f.Q = np.array([[model.process_std**2]])
    out = []
    for k, y in enumerate(ys, start=1):
        if restart is not None and k > 1:
            f.x = np.array([restart.means[0, k - 2]])
            f.P = np.array([[restart.variances[0, k - 2]]])
        f.F = np.atleast_2d(model.transition_slope(f.x, k))
        f.x = model.transition(f.x, k)
        f.P = f.F @ f.P @ f.F.T + f.Q
        f.update(np.array([y]), lambda x: np.atleast_2d(model.measurement_slope(x)),
                 model.measurement, R=np.array([[model.noise_std**2]]))
        out.append((f.x[0], f.P[0, 0]))
    return np.array(out)


def _filterpy_ukf(model: ScalarModel, ys: np.ndarray, ut: tuple[float, float, float],
                  restart: ScalarEstimates | None = None) -> np.ndarray:
    f = UnscentedKalmanFilter(dim_x=1, dim_z=1, dt=1.0, hx=model.measurement,
                              fx=lambda x, dt, k: model.transition(x, k),
                              points=MerweScaledSigmaPoints(1, *ut))
    f.x = np.array([model.prior_mean])
    f.P = np.array([[model.prior_std**2]])
    f.Q = np.array([[model.process_std**2]])
    f.R = np.array([[model.noise_std**2]])
    out = []
    for k, y in enumerate(ys, start=1):
        if restart is not None and k > 1:
            f.x = np.array([restart.means[0, k - 2]])
            f.P = np.array([[restart.variances[0, k - 2]]])
        f.predict(k=k)
        f.update(np.array([y]))
        out.append((f.x[0], f.P[0, 0]))
    return np.array(out)


def _gap(ours: ScalarEstimates, oracle: np.ndarray) -> float:
    return float(max(np.max(np.abs(ours.means[0] - oracle[:, 0]) / np.abs(oracle[:, 0])),
                     np.max(np.abs(ours.variances[0] - oracle[:, 1]) / oracle[:, 1])))


@pytest.mark.parametrize("params", ["classic", "thesis"])
def test_scalar_ekf_equals_filterpy(params: str) -> None:
    model, _, ys = _data(params)
    assert _gap(scalar_ekf(model, ys[None]), _filterpy_ekf(model, ys)) <= RTOL


@pytest.mark.parametrize("params", ["classic", "thesis"])
@pytest.mark.parametrize("ut", [(0.5, 2.0, 0.0), (1.0, 0.0, 2.0), (1e-3, 2.0, 0.0)])
def test_scalar_ukf_equals_filterpy(params: str, ut: tuple[float, float, float]) -> None:
    """Whole runs where the filter is well conditioned; step by step (from the same posterior)
    for all, including the default alpha = 1e-3 whose UNGM runs blow up (see the table)."""
    model, _, ys = _data(params)
    ours = scalar_ukf(model, ys[None], *ut)
    oracle = _filterpy_ukf(model, ys, ut, restart=ours)
    tolerance = RTOL
    if ut[0] < 0.1:
        # Weights of -1e6 and 5e5 amplify rounding: measure filterpy's own sensitivity to a
        # one-ulp change of its inputs and require our result within a few times that.
        floor = 0.0
        for ulps in (1, -1):
            nudged = ScalarEstimates(ours.means * (1 + ulps * 2.2e-16),
                                     ours.variances * (1 + ulps * 2.2e-16), ours.degenerate)
            floor = max(floor, _gap(ScalarEstimates(oracle[None, :, 0], oracle[None, :, 1],
                                                    ours.degenerate),
                                    _filterpy_ukf(model, ys, ut, restart=nudged)))
        tolerance = max(RTOL, 3 * floor)
        assert floor < 1e-4
    assert _gap(ours, oracle) <= tolerance
    if ut[0] == 0.5:
        assert _gap(ours, _filterpy_ukf(model, ys, ut)) <= RTOL


def test_scalar_ekf_step_by_step_equals_filterpy() -> None:
    model, _, ys = _data("classic", seed=4)
    ours = scalar_ekf(model, ys[None])
    assert _gap(ours, _filterpy_ekf(model, ys, restart=ours)) <= RTOL


def test_repeats_are_independent_of_the_repeat_count() -> None:
    small = dict(particles=300, grid_points=400)
    three = run_ungm("classic", repeats=3, seed=5, **small)
    one = run_ungm("classic", repeats=1, seed=6, **small)
    np.testing.assert_array_equal(three.truth[1], one.truth[0])
    for method in METHODS:  # same draws; only summation order (BLAS, pruning) may differ
        np.testing.assert_allclose(three.estimates[method][1], one.estimates[method][0],
                                   rtol=1e-12, atol=1e-12)
    again = run_ungm("classic", repeats=3, seed=5, **small)
    for method in METHODS:
        np.testing.assert_array_equal(three.estimates[method], again.estimates[method])


def test_table_scores_and_json() -> None:
    result = run_ungm("thesis", repeats=2, particles=300, grid_points=600)
    assert [row["method"] for row in result.table] == list(METHODS)
    for row in result.table:
        errors = result.errors[row["method"]]
        per_run = errors.mean(axis=1)
        assert row["mean_error"] == pytest.approx(per_run.mean())
        # the sample std, n - 1 (engine.sweeps.mean_std)
        assert row["mean_error_std"] == pytest.approx(per_run.std(ddof=1))
        assert row["rmse"] == pytest.approx(np.sqrt((errors**2).mean(axis=1)).mean())
        assert row["repeats"] == 2 and row["runtime_s"] >= 0
        assert ("rms_from_grid" in row) == (row["method"] != "grid")
    out = json.loads(json.dumps(result.to_json()))
    assert out["params"] == "thesis" and out["repeats"] == 2 and out["seeds"] == [0, 1]
    assert np.array(out["truth"]).shape == (2, 101)
    assert np.array(out["observations"]).shape == (2, 100)
    assert np.array(out["estimates"]["grid"]).shape == (2, 100)


def test_classic_ranking() -> None:
    """Gordon et al.'s ordering on the classic model: the particle filter is close to the exact
    grid posterior mean and several times better than the EKF."""
    result = run_ungm("classic", repeats=6, particles=1000)
    rmse = {row["method"]: row["rmse"] for row in result.table}
    assert rmse["grid"] < 1.1 * rmse["bootstrap"]
    assert rmse["bootstrap"] < 0.5 * rmse["ekf"]
    assert rmse["ukf-julier"] < rmse["ekf"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m engine")
    add_ungm_parser(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_prints_the_table_and_writes_json(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "ungm.json"
    args = _parser().parse_args(["ungm", "--params", "thesis", "--repeats", "2", "--particles",
                                 "200", "--grid-points", "500", "--json", str(path)])
    assert args.handler(args) == 0
    printed = capsys.readouterr().out
    assert "mean error" in printed and "RMSE" in printed
    for method in METHODS:
        assert method in printed
    saved = json.loads(path.read_text())
    assert saved["repeats"] == 2 and saved["grid_points"] == 500
    assert [row["method"] for row in saved["table"]] == list(METHODS)


@pytest.mark.parametrize("argv", [["ungm", "--repeats", "0"], ["ungm", "--params", "other"],
                                  ["ungm", "--grid-points", "1"]])
def test_cli_rejects_bad_arguments(argv: list[str]) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(argv)
