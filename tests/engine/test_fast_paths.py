"""The particle filters' compiled fast paths (issue 13's speed targets) against the general code
they stand in for: the same numbers (exactly where the arithmetic is the same, to rounding where
it is reordered)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.filters import collectors, particle, proposals
from engine.filters.particle import EXP_UNDERFLOW, NEGLIGIBLE_LOG_WEIGHT, normalise_log_weights
from engine.filters.proposals import linearize, pinhole_table, standard_normal
from engine.motion_models import RandomWalk
from engine.sensors.pinhole import PinholeCamera, look_at_rotation


def _cameras(distorted: bool) -> PinholeCamera:
    positions = np.array([[4.0, 0.0, 2.6], [0.0, 4.0, 2.6], [-4.0, -1.0, 2.0]])
    rotation = look_at_rotation(positions, np.broadcast_to([0.0, 0.0, 0.9], positions.shape))
    distortion = np.zeros((3, 5))
    if distorted:
        distortion[:] = [-0.21, 0.05, 1e-3, -2e-3, -0.01]
    return PinholeCamera(
        rotation=rotation,
        translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=np.tile([1400.0, 1380.0], (3, 1)),
        principal_point_px=np.tile([1024.0, 544.0], (3, 1)),
        image_size_px=np.tile([2048.0, 1088.0], (3, 1)),
        distortion=distortion,
        noise_std_px=np.full(3, 0.3),
    )


def test_standard_normal_is_numpys_draw():
    """The compiled draw gives ``Generator.standard_normal``'s numbers and leaves the Generator
    where numpy would."""
    expected_rng, rng = np.random.default_rng(11), np.random.default_rng(11)
    expected = expected_rng.standard_normal((300, 4, 3))
    np.testing.assert_array_equal(standard_normal(rng, (300, 4, 3)), expected)
    assert rng.random() == expected_rng.random()


@pytest.mark.parametrize("distorted", [False, True])
def test_compiled_pinhole_linearisation_is_the_sensors(distorted):
    """``linearize`` with the camera table (compiled) against the sensor's ``jacobian`` and
    ``project`` (numpy): the same Jacobian and residual to rounding, NaN in the same places (a
    point behind a camera, a camera that did not see the marker)."""
    sensor = _cameras(distorted)
    rng = np.random.default_rng(2)
    points = rng.normal([0.0, 0.0, 0.9], 0.4, (6, 5, 3))
    points[0, 0] = [6.0, 0.0, 2.6]  # behind camera 0 (beyond its centre on its axis)
    measured = sensor.project(rng.normal([0.0, 0.0, 0.9], 0.4, (5, 3)))
    measured += rng.normal(0.0, 0.3, measured.shape)
    measured[1, 2] = np.nan
    general = linearize(sensor, points, measured)
    compiled = linearize(sensor, points, measured, pinhole_table(sensor))
    for a, b in zip(general, compiled, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        finite = np.isfinite(a)
        assert finite.sum() > 0.8 * a.size
        scale = np.abs(a[finite]).max()
        np.testing.assert_allclose(b[finite], a[finite], rtol=1e-12, atol=1e-12 * scale)
    assert np.isnan(compiled[0][0, 0, :2]).all()  # camera 0's two rows behind it


def test_position_only_draw_is_the_general_draw():
    """``_shared_draw_3d`` (S = D = 3) against ``_shared_draw`` on the same terms and normals,
    with a full 3 x 3 transition: the same draws and increments to rounding."""
    rng = np.random.default_rng(5)
    n, markers, d = 40, 3, 3
    states = rng.normal(0.0, 1.0, (n, markers, d))
    transition = np.eye(d) + 0.1 * rng.normal(size=(d, d))
    centre = rng.normal(0.0, 1.0, (markers, d))
    terms = [rng.normal(0.0, 1.0, (markers, d)), rng.normal(0.0, 1.0, (markers, d, d)),
             rng.normal(0.0, 1.0, (markers, d, d)), rng.normal(0.0, 1.0, (markers, d)),
             rng.normal(0.0, 1.0, (markers, d, d)), rng.normal(0.0, 1.0, markers),
             rng.normal(0.0, 1.0, markers)]
    noise = rng.normal(0.0, 1.0, (n, markers, d))
    general_out, general_inc = np.empty_like(states), np.empty((n, markers))
    rows, columns, values = proposals.nonzeros(transition)
    no_gain = proposals.nonzeros(np.zeros((0, d)))
    proposals._shared_draw(states, rows, columns, values, centre, *terms, *no_gain,
                           np.zeros((0, 0)), noise, np.zeros((0, 0, 0)), general_out,
                           general_inc)
    out, increments = np.empty_like(states), np.empty((n, markers))
    proposals._shared_draw_3d(states, transition, centre, *terms, noise,
                              np.random.default_rng(0), out, increments)
    np.testing.assert_allclose(out, general_out, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(increments, general_inc, rtol=1e-12, atol=1e-11)
    # no normals given: drawn from the Generator, as rng.standard_normal((N, M, 3)) draws them
    drawn, drawn_inc = np.empty_like(states), np.empty((n, markers))
    proposals._shared_draw_3d(states, transition, centre, *terms, np.zeros((0, 0, 0)),
                              np.random.default_rng(12), drawn, drawn_inc)
    given = np.empty_like(states)
    proposals._shared_draw_3d(states, transition, centre, *terms,
                              np.random.default_rng(12).standard_normal((n, markers, d)),
                              np.random.default_rng(0), given, np.empty((n, markers)))
    np.testing.assert_array_equal(drawn, given)
    np.testing.assert_array_equal(drawn_inc, increments)


def test_weighted_moments_3d_is_the_general_loop():
    """The D = 3 moments against the general loop: the same sums in the same order."""
    rng = np.random.default_rng(8)
    positions = rng.normal([1.0, -2.0, 0.9], 0.01, (500, 4, 3))
    weights = rng.dirichlet(np.ones(500), 4).T
    mean, cov = collectors.weighted_moments(positions, weights)
    general_mean, general_cov = np.empty((4, 3)), np.empty((4, 3, 3))
    collectors._weighted_moments(positions, weights, general_mean, general_cov)
    np.testing.assert_allclose(mean, general_mean, rtol=1e-15, atol=0)
    np.testing.assert_allclose(cov, general_cov, rtol=1e-9, atol=1e-18)
    exact = np.einsum("nm,nmp,nmq->mpq", weights, positions - mean, positions - mean)
    np.testing.assert_allclose(cov, exact, rtol=1e-6)


def test_underflowing_weights_are_exps_zeros():
    """``normalise_log_weights`` exponentiates only the log-weights above EXP_UNDERFLOW: the
    same weights, bit for bit, as exponentiating every one (the far ones are exactly 0, the
    subnormal range included), with -inf and a column that underflows all but its maximum."""
    rng = np.random.default_rng(9)
    log_weights = rng.uniform(-2000.0, 0.0, (1000, 5))
    log_weights[:, 1] = rng.uniform(-760.0, -700.0, 1000)  # across the subnormal range
    log_weights[0, 1] = 0.0
    log_weights[5, 2] = -np.inf
    log_weights[:, 3] = -1e6
    log_weights[7, 3] = 3.0
    shifted, weights = normalise_log_weights(log_weights)
    expected_shifted = log_weights - log_weights.max(axis=0)
    expected = np.exp(expected_shifted)  # every entry, as before the fast path
    particle._normalise_columns(expected, expected_shifted)
    np.testing.assert_array_equal(weights, expected)
    np.testing.assert_array_equal(shifted, expected_shifted)
    np.testing.assert_allclose(weights.sum(axis=0), 1.0, rtol=1e-12)
    assert np.exp(EXP_UNDERFLOW) == 0.0
    assert (weights[:, 1] > 0).sum() > 1  # subnormal weights kept


def test_3d_weight_floor_zeroes_only_negligible_weights():
    """With the 3D floor, weights below exp(NEGLIGIBLE_LOG_WEIGHT) of the best are exactly 0
    and none is subnormal; the others are the exact weights to rounding (their sum is short by
    less than N exp(-650))."""
    rng = np.random.default_rng(10)
    log_weights = rng.uniform(-900.0, 0.0, (2000, 3))
    exact_shifted, exact = normalise_log_weights(log_weights)
    shifted, weights = normalise_log_weights(log_weights, NEGLIGIBLE_LOG_WEIGHT)
    below = log_weights - log_weights.max(axis=0) <= NEGLIGIBLE_LOG_WEIGHT
    assert below.any() and (exact[below] > 0).any()  # exact has subnormal weights there
    assert np.all(weights[below] == 0.0)
    assert not np.any((weights > 0) & (weights < np.finfo(float).tiny))
    np.testing.assert_allclose(weights[~below], exact[~below], rtol=1e-14)
    np.testing.assert_allclose(shifted, exact_shifted, rtol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_gather_with_a_step_is_gather_then_random_walk(dim):
    """``gather_rows`` with a random-walk step: the gathered rows propagated by
    ``RandomWalk.propagate``, bit for bit, the Generator left where propagate leaves it."""
    rng = np.random.default_rng(10)
    states = rng.normal(0.0, 1.0, (400, 5, dim))
    ancestors = np.sort(rng.integers(0, 400, (400, 5)), axis=0)
    walk = RandomWalk(0.02, dim)
    fused_rng, plain_rng = np.random.default_rng(11), np.random.default_rng(11)
    fused = particle.gather_rows(states, ancestors, step_std_m=0.02, rng=fused_rng)
    plain = walk.propagate(particle.gather_rows(states, ancestors), plain_rng)
    np.testing.assert_array_equal(fused, plain)
    assert fused_rng.bit_generator.state == plain_rng.bit_generator.state


def test_weight_update_in_one_pass_is_the_passes_one_by_one():
    """``update_log_weights`` (sum and maxima in one pass) against ``column_max``,
    ``add_usable`` and ``normalise_log_weights``: the same numbers, bit for bit, with every
    column usable and with a NaN, an all -inf and a +inf column (those keep their log w)."""
    rng = np.random.default_rng(12)
    log_weights = normalise_log_weights(rng.uniform(-50.0, 0.0, (300, 6)))[0]
    increments = rng.uniform(-900.0, 0.0, (300, 6))
    increments[4, 1] = -np.inf
    broken = increments.copy()
    broken[7, 2] = np.nan
    broken[:, 3] = -np.inf
    broken[9, 4] = np.inf
    for incr in (increments, broken):
        best = particle.column_max(incr)
        expected = normalise_log_weights(
            particle.add_usable(log_weights.copy(), incr, np.isfinite(best)),
            NEGLIGIBLE_LOG_WEIGHT,
        )
        got_best, *got = particle.update_log_weights(
            log_weights.copy(), incr, NEGLIGIBLE_LOG_WEIGHT
        )
        np.testing.assert_array_equal(got_best, best)
        for a, b in zip(got, expected, strict=True):
            np.testing.assert_array_equal(a, b)
    assert np.isfinite(particle.column_max(increments)).all()
