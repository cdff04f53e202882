"""The grid (point-mass) filter: against a dense brute-force grid, an exact Kalman filter, and
as the reference the bootstrap particle filter converges to on the classic UNGM."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr

from engine.filters.grid import SCATTER_PROBLEMS, Grid, grid_filter, transition_kernel
from engine.filters.scalar import ScalarModel, scalar_bootstrap, scalar_ekf
from engine.run import random_streams
from engine.ungm import UNGM_PARAMS, UngmParams, simulate_ungm, ungm_model


def _observations(model: ScalarModel, seeds: range, steps: int = 100) -> np.ndarray:
    return np.stack([simulate_ungm(model, steps, random_streams(s)[0])[1] for s in seeds])


def _dense_grid(model: ScalarModel, observations: np.ndarray, points: int) -> np.ndarray:
    """The textbook O(G²) point-mass filter, no pruning or banding, one problem at a time."""
    grid = Grid.uniform(model.state_bound, points)
    x = grid.centres
    edges = grid.first_edge + grid.width * np.arange(points + 1)

    def cells(mean: np.ndarray, std: float) -> np.ndarray:  # (G, len(mean))
        cdf = ndtr((edges[:, None] - mean[None, :]) / std)
        return np.diff(cdf, axis=0)

    means = np.empty(observations.shape)
    for r, ys in enumerate(observations):
        w = cells(np.array([model.prior_mean]), model.prior_std)[:, 0]
        w /= w.sum()
        for k, y in enumerate(ys, start=1):
            w = cells(model.transition(x, k), model.process_std) @ w
            w *= np.exp(-0.5 * ((y - model.measurement(x)) / model.noise_std) ** 2)
            w /= w.sum()
            means[r, k - 1] = x @ w
    return means


@pytest.mark.parametrize("params", ["classic", "thesis"])
def test_pruned_banded_grid_equals_the_dense_grid(params: str) -> None:
    model = ungm_model(UNGM_PARAMS[params])
    observations = _observations(model, range(2), steps=15)
    ours = grid_filter(model, observations, points=400).means
    np.testing.assert_allclose(ours, _dense_grid(model, observations, 400), rtol=0, atol=1e-9)


@pytest.mark.parametrize("std", [3.0, 0.003])
def test_transition_kernel_conserves_mass(std: float) -> None:
    grid = Grid.uniform(60.0, 3000)
    means = np.array([-12.3, 0.0, 0.017, 25.5])  # at least 10 std inside the grid
    kernel = transition_kernel(grid, means, std)
    np.testing.assert_allclose(kernel.sum(axis=0), 1.0, atol=1e-14)
    np.testing.assert_allclose(grid.centres @ kernel, means, atol=max(1e-9, grid.width))
    if std < grid.width:  # narrower than a cell: (almost) all mass in the cell holding the mean
        cell = np.floor((means - grid.first_edge) / grid.width).astype(int)
        assert (kernel[cell, np.arange(means.size)] > 0.5).all()
    # a mean far off the grid loses its mass instead of wrapping or crashing
    assert transition_kernel(grid, np.array([500.0]), std).sum() == 0.0


def test_grid_equals_the_exact_kalman_filter_on_a_linear_gaussian_model() -> None:
    model = ScalarModel(
        transition=lambda x, k: 0.9 * x + math.sin(k),
        transition_slope=lambda x, k: np.full_like(x, 0.9),
        measurement=lambda x: x,
        measurement_slope=lambda x: np.ones_like(x),
        process_std=1.0, noise_std=0.5, prior_mean=1.0, prior_std=2.0, state_bound=30.0,
    )
    rng = np.random.default_rng(3)
    x = model.prior_mean + model.prior_std * rng.standard_normal(4)
    ys = []
    for k in range(1, 51):
        x = model.transition(x, k) + rng.standard_normal(4)
        ys.append(x + 0.5 * rng.standard_normal(4))
    observations = np.stack(ys, axis=1)
    exact = scalar_ekf(model, observations)  # the EKF of a linear model is the Kalman filter
    grid = grid_filter(model, observations, points=2000)
    np.testing.assert_allclose(grid.means, exact.means, atol=2e-4)
    np.testing.assert_allclose(grid.variances, exact.variances, rtol=2e-3)
    assert not grid.degenerate.any()


def test_bootstrap_converges_to_the_grid_posterior_mean() -> None:
    """RMS gap between the particle and grid posterior means falls like 1/sqrt(N) (measured:
    about 2, 0.4, 0.12 at N = 100, 1000, 10000), while a particle filter with a wrong process
    noise, or the EKF, stays far from the grid."""
    model = ungm_model(UNGM_PARAMS["classic"])
    seeds = range(2)
    observations = _observations(model, seeds)
    reference = grid_filter(model, observations, points=2000).means

    def gap(n: int, m: ScalarModel = model) -> float:
        rngs = [np.random.default_rng([s, n]) for s in seeds]
        means = scalar_bootstrap(m, observations, n, rngs).means
        return float(np.sqrt(np.mean((means - reference) ** 2)))

    gaps = [gap(n) for n in (100, 1000, 16000)]
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 0.2
    assert gaps[2] < 0.2 * gaps[0]
    wrong = ungm_model(UngmParams("wrong", process_std=2 * math.sqrt(10.0), noise_std=1.0))
    assert gap(16000, wrong) > 4 * gaps[2]
    ekf = scalar_ekf(model, observations).means
    assert np.sqrt(np.mean((ekf - reference) ** 2)) > 25 * gaps[2]


def test_mass_leaving_the_grid_is_flagged_not_nan() -> None:
    """A transition that jumps off the grid at step 2 leaves nothing to update: flagged, and
    the filter goes on from a uniform posterior; far-off observations are handled in the log
    domain without flags."""
    model = ScalarModel(
        transition=lambda x, k: x + (1000.0 if k == 2 else 0.0),
        transition_slope=lambda x, k: np.ones_like(x),
        measurement=lambda x: x,
        measurement_slope=lambda x: np.ones_like(x),
        process_std=1.0, noise_std=1.0, prior_mean=0.0, prior_std=1.0, state_bound=20.0,
    )
    out = grid_filter(model, np.array([[1e6, 3.0, 2.0, 2.0]]), points=300)
    assert np.isfinite(out.means).all() and np.isfinite(out.variances).all()
    assert out.degenerate[0].tolist() == [False, True, False, False]
    assert abs(out.means[0, 3] - 2.0) < 1.0


def test_many_problems_at_once_equal_one_at_a_time() -> None:
    """Beyond SCATTER_PROBLEMS problems the prediction is a dense matrix product instead."""
    model = ungm_model(UNGM_PARAMS["classic"])
    observations = _observations(model, range(SCATTER_PROBLEMS + 1), steps=20)
    together = grid_filter(model, observations, points=500)
    for r in (0, SCATTER_PROBLEMS):
        alone = grid_filter(model, observations[r : r + 1], points=500)
        # the pruned sets differ (a union over problems) by cells of relative weight < 1e-16
        np.testing.assert_allclose(together.means[r], alone.means[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(together.variances[r], alone.variances[0], rtol=1e-10)
