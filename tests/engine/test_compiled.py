"""The compiled kernels against the plain numpy formulas they replace (the oracles)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.compiled import kernel
from engine.filters.likelihood import ATAN_COEFFICIENTS, TAN_PI_8, atan2, bearing_log_likelihood
from engine.filters.particle import (
    column_max,
    gather_rows,
    normalise_log_weights,
    weighted_moments,
)
from engine.metrics import PosteriorMass
from engine.motion_models import ConstantVelocity, RandomWalk
from engine.resampling import exponential_spacings, inverse_cdf


@kernel
def _atan2_many(y, x):
    out = np.empty(y.size)
    for i in range(y.size):
        out[i] = atan2(y[i], x[i])
    return out


def test_arctangent_matches_numpy_everywhere():
    rng = np.random.default_rng(0)
    y, x = rng.standard_normal(400_000), rng.standard_normal(400_000)
    scale = 10.0 ** rng.uniform(-8, 4, 400_000)
    y, x = y * scale, x * scale
    assert np.abs(_atan2_many(y, x) - np.arctan2(y, x)).max() < 2e-13
    # axes, diagonals, signed zeros and the branch cut at -pi / pi
    edge = np.array([0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 3.0])
    yy, xx = np.meshgrid(edge, edge)
    got, want = _atan2_many(yy.ravel(), xx.ravel()), np.arctan2(yy.ravel(), xx.ravel())
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-13)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def _odd_polynomial(coefficients, s):
    return s * np.polynomial.polynomial.polyval(s * s, coefficients)


def test_the_fitting_script_regenerates_the_arctangent_coefficients():
    """``tools/fit_arctangent.py`` refits the polynomial; its fit is the code's: the same
    function to within one ulp of atan on [0, tan(pi/8)] (5.6e-17 measured), the same max
    error, and coefficients within 1e-7 relative (5e-9 measured: the high ones of a Vandermonde
    least-squares fit move with the solver's rounding, the function does not)."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, str(root / "tools" / "fit_arctangent.py"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    fitted = np.array(json.loads(done.stdout)["coefficients"])
    code = np.array(ATAN_COEFFICIENTS)
    assert fitted.shape == code.shape
    np.testing.assert_allclose(fitted, code, rtol=1e-7)
    assert abs(fitted[0] - code[0]) < 1e-15
    s = np.linspace(0.0, TAN_PI_8, 200_001)
    assert np.abs(_odd_polynomial(fitted, s) - _odd_polynomial(code, s)).max() <= 1.2e-16
    fit_error = np.abs(_odd_polynomial(fitted, s) - np.arctan(s)).max()
    code_error = np.abs(_odd_polynomial(code, s) - np.arctan(s)).max()
    assert fit_error < 2e-13
    assert abs(fit_error - code_error) <= 1.2e-16


def _numpy_log_likelihood(positions, bearings, cameras, noise):
    predicted = np.arctan2(
        positions[..., None, 1] - cameras[:, 1], positions[..., None, 0] - cameras[:, 0]
    )
    innovation = np.angle(np.exp(1j * (bearings - predicted)))  # wrapped to (-pi, pi]
    return np.nansum(-0.5 * (innovation / noise) ** 2, axis=-1)


@pytest.mark.parametrize("particles", [1, 7, 511, 512, 513, 3000])
def test_bearing_likelihood_matches_numpy(particles):
    rng = np.random.default_rng(particles)
    cameras = rng.uniform(-15, 15, (5, 2))
    positions = rng.uniform(-12, 12, (particles, 4, 2))
    bearings = rng.uniform(-np.pi, np.pi, (4, 5))
    bearings[1, [0, 3]] = np.nan  # unobserved cameras contribute nothing
    bearings[3] = np.nan  # a marker no camera sees: zero log-likelihood
    noise = rng.uniform(0.001, 0.05, 5)
    got = bearing_log_likelihood(positions, bearings, cameras, noise)
    want = _numpy_log_likelihood(positions, bearings, cameras, noise)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
    assert np.all(got[:, 3] == 0.0)


def test_bearing_likelihood_reads_positions_of_longer_states():
    """Constant-velocity states (N, M, 4): the likelihood uses the first two components."""
    rng = np.random.default_rng(4)
    states = rng.normal(size=(100, 3, 4))
    cameras, bearings, noise = rng.normal(size=(2, 2)) * 10, rng.normal(size=(3, 2)), np.ones(2)
    np.testing.assert_allclose(
        bearing_log_likelihood(states[..., :2], bearings, cameras, noise),
        _numpy_log_likelihood(states[..., :2], bearings, cameras, noise),
        rtol=1e-10,
    )


def test_random_walk_draws_numpys_normals_and_leaves_the_generator_where_numpy_would():
    states = np.random.default_rng(0).normal(size=(300, 5, 2))
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    got = RandomWalk(step_std_m=0.03).propagate(states.copy(), a)
    want = states + 0.03 * b.standard_normal(states.shape)
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-17)  # a fused multiply-add
    assert a.random() == b.random()


def test_constant_velocity_step_matches_the_matrices():
    model = ConstantVelocity(accel_std_m_s2=2.0, frame_period_s=0.01, prior_velocity_std_m_s=1)
    states = np.random.default_rng(0).normal(size=(200, 3, 4))
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    got = model.propagate(states.copy(), a)
    accel = 2.0 * b.standard_normal((200, 3, 2))
    dt = 0.01
    noise = np.concatenate([dt * dt / 2 * accel, dt * accel], axis=-1)
    want = states @ model.transition().T + noise
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
    assert a.random() == b.random()


def test_exponential_spacings_are_numpys_exponentials():
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    got = exponential_spacings(1000, 3, a)
    sums = np.cumsum(b.standard_exponential((1001, 3)), axis=0)
    np.testing.assert_allclose(got, sums[:-1] / sums[-1], rtol=1e-14)
    assert np.all(np.diff(got, axis=0) >= 0) and got.min() > 0 and got.max() < 1
    assert a.random() == b.random()


def _searchsorted_oracle(weights, uniforms):
    cumulative = np.cumsum(weights, axis=0)
    cumulative[-1] = np.inf
    columns = [
        np.searchsorted(cumulative[:, j], uniforms[:, j], side="right")
        for j in range(weights.shape[1])
    ]
    return np.stack(columns, axis=1)


@settings(max_examples=60, deadline=None)
@given(
    particles=st.integers(1, 300),
    draws=st.integers(0, 300),
    zero_fraction=st.floats(0, 0.9),
    seed=st.integers(0, 2**32 - 1),
    sort=st.booleans(),
)
def test_inverse_cdf_matches_searchsorted(particles, draws, zero_fraction, seed, sort):
    rng = np.random.default_rng(seed)
    weights = rng.exponential(size=(particles, 3))
    weights[rng.random((particles, 3)) < zero_fraction] = 0.0
    weights[0] += 1e-6
    weights /= weights.sum(axis=0)
    uniforms = rng.random((draws, 3))
    if sort:
        uniforms.sort(axis=0)
    got = inverse_cdf(weights, uniforms)
    assert got.shape == (draws, 3)
    np.testing.assert_array_equal(got, _searchsorted_oracle(weights, uniforms))


def test_inverse_cdf_handles_uniforms_at_the_bin_edges():
    weights = np.array([[0.25], [0.0], [0.25], [0.5]])
    uniforms = np.array([[0.0], [0.25], [0.25], [0.5], [0.999999]])
    np.testing.assert_array_equal(inverse_cdf(weights, uniforms).ravel(), [0, 2, 2, 3, 3])


def test_normalise_log_weights_is_a_log_sum_exp():
    from scipy.special import logsumexp

    rng = np.random.default_rng(2)
    log_weights = rng.normal(scale=300, size=(1000, 6))  # spans far beyond exp's range
    original = log_weights.copy()
    normalised, weights = normalise_log_weights(log_weights)
    np.testing.assert_allclose(normalised, original - logsumexp(original, axis=0), atol=1e-10)
    np.testing.assert_allclose(weights, np.exp(normalised), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(weights.sum(axis=0), 1.0, rtol=1e-12)
    assert np.array_equal(log_weights, original)  # the input is not modified


def test_column_max_propagates_nan_and_infinities():
    values = np.array([[1.0, -np.inf, 3.0, np.nan], [2.0, -np.inf, np.inf, 0.0]])
    got = column_max(values)
    assert got[0] == 2.0 and got[1] == -np.inf and got[2] == np.inf and math.isnan(got[3])
    late_nan = np.array([[1.0], [np.nan], [5.0]])
    assert math.isnan(column_max(late_nan)[0])


def test_weighted_moments_match_numpy():
    rng = np.random.default_rng(5)
    positions = rng.normal(loc=[3.0, -7.0], scale=[0.2, 0.05], size=(2000, 4, 2))
    weights = rng.exponential(size=(2000, 4))
    weights /= weights.sum(axis=0)
    mean, cov = weighted_moments(positions, weights)
    for m in range(4):
        np.testing.assert_allclose(mean[m], weights[:, m] @ positions[:, m], rtol=1e-13)
        np.testing.assert_allclose(
            cov[m], np.cov(positions[:, m].T, aweights=weights[:, m], bias=True), atol=1e-12
        )


def test_gather_rows_is_fancy_indexing():
    rng = np.random.default_rng(6)
    states = rng.normal(size=(50, 3, 4))
    ancestors = rng.integers(0, 50, size=(50, 3))
    np.testing.assert_array_equal(
        gather_rows(states, ancestors), states[ancestors, np.arange(3)]
    )


def test_posterior_mass_matches_numpy():
    rng = np.random.default_rng(7)
    truth = rng.normal(size=(3, 4, 2))
    truth[1, 2] = np.nan  # unknown truth: NaN mass
    positions = truth[1][None] + rng.normal(scale=0.1, size=(500, 4, 2))
    weights = rng.exponential(size=(500, 4))
    weights /= weights.sum(axis=0)
    mass = PosteriorMass(truth, radii_mm=[50.0, 100.0, 200.0])
    mass(1, positions, weights)
    squared = ((positions - truth[1]) ** 2).sum(axis=-1)
    for r, radius_m in enumerate([0.05, 0.1, 0.2]):
        want = np.where(squared <= radius_m**2, weights, 0.0).sum(axis=0)
        want[2] = np.nan
        np.testing.assert_allclose(mass.mass[r, 1], want, rtol=1e-12)


@pytest.mark.parametrize("lag", [1, 3, 7, 50])
def test_fixed_lag_genealogy_matches_composing_the_parents(lag):
    from engine.filters.particle import CloudHistory
    from engine.smoothing import fixed_lag_indices

    frames, particles, columns = 12, 30, 3
    history = CloudHistory.allocate(frames, particles, columns, 2)
    rng = np.random.default_rng(lag)
    history.parents[:] = rng.integers(0, particles, size=history.parents.shape)
    got, weight_frames = fixed_lag_indices(history, lag)
    for k in range(frames):
        assert weight_frames[k] == min(k + lag, frames - 1)
        a = np.broadcast_to(np.arange(particles)[:, None], (particles, columns))
        for f in range(weight_frames[k] - 1, k - 1, -1):
            a = np.take_along_axis(history.parents[f], a, axis=0)
        np.testing.assert_array_equal(got[k], a)
