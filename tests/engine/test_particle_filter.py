"""Particle filters against an exact Kalman filter on a linear-Gaussian model."""

import numpy as np
import pytest

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.particle import LOG_UNDERFLOW, MarkerClouds, run_clouds, run_particle_filter
from engine.spec import FilterSpec
from tests.engine.linear_gaussian import P0_M, Q_M, gaussian_log_likelihood, kalman_rts, simulate
from tests.engine.linear_gaussian import problem as linear_problem

T, M = 60, 3


def _linear_gaussian_data(seed=0):
    return simulate(T, M, slice(20, 30), seed)


def _kalman(observations, prior_mean):
    moments = kalman_rts(observations, prior_mean)
    return moments.mean, moments.var


def _problem(prior_mean):
    return linear_problem(prior_mean, T)


_gaussian_log_likelihood = gaussian_log_likelihood


def _filter_linear(prior_mean, spec, log_likelihood, ess_fraction=np.inf):
    """The particle filter on the linear-Gaussian problem (filter stream seed 1)."""
    return run_particle_filter(
        _problem(prior_mean),
        spec,
        np.random.default_rng(1),
        FilterHooks(),
        ess_fraction,
        log_likelihood=log_likelihood,
    )


@pytest.mark.parametrize("ess_fraction", [np.inf, 0.5])
def test_particle_filter_matches_kalman_at_large_n(ess_fraction):
    truth, observations = _linear_gaussian_data()
    prior_mean = truth[0] + 0.02
    kf_mean, kf_var = _kalman(observations, prior_mean)
    spec = FilterSpec(particles=20000, process_noise_m=Q_M, prior_std_m=P0_M)
    out = _filter_linear(prior_mean, spec, _gaussian_log_likelihood(observations), ess_fraction)
    # The Monte Carlo error of a posterior mean is about sqrt(var / ESS) (more after resampling,
    # whose duplicates the ESS of the weights does not see): every frame within 10 such
    # standard errors, and on average within 0.03 posterior std (about 2.5x what N = 20000
    # gives; N = 30 misses it, below).
    z = np.abs(out.estimates_m - kf_mean) / np.sqrt(kf_var)
    standard_error = np.sqrt(kf_var / out.ess[..., None])
    assert np.max(np.abs(out.estimates_m - kf_mean) / standard_error) < 10
    assert z.mean() < 0.03, z.mean()
    pf_var = np.stack([out.covariances_m2[..., 0, 0], out.covariances_m2[..., 1, 1]], axis=-1)
    # A variance estimated from ESS effective draws has relative error about sqrt(2 / ESS).
    relative = np.abs(pf_var / kf_var - 1)
    assert np.all(relative <= 10 * np.sqrt(2 / out.ess[..., None]))
    assert relative.mean() < 0.05
    # The unobserved stretch widens the posterior exactly as the Kalman filter says.
    assert kf_var[29, 1, 0] > 5 * kf_var[19, 1, 0]
    assert pf_var[29, 1, 0] > 5 * pf_var[19, 1, 0]


def test_small_particle_count_is_measurably_worse():
    """The oracle comparison can fail: at N = 30 the same check does not hold."""
    truth, observations = _linear_gaussian_data()
    kf_mean, kf_var = _kalman(observations, truth[0])
    spec = FilterSpec(particles=30, process_noise_m=Q_M, prior_std_m=P0_M)
    out = _filter_linear(truth[0], spec, _gaussian_log_likelihood(observations), np.inf)
    z = np.abs(out.estimates_m - kf_mean) / np.sqrt(kf_var)
    assert z.mean() > 0.03


def test_underflowing_likelihood_is_flagged_not_nan():
    """Every particle far from the data: weights underflow in the linear domain."""
    truth, observations = _linear_gaussian_data()
    far_prior = truth[0] + 50.0  # 50 m away, 600 sigma
    spec = FilterSpec(particles=500, process_noise_m=1e-3, prior_std_m=P0_M)
    out = _filter_linear(far_prior, spec, _gaussian_log_likelihood(observations), np.inf)
    assert out.degenerate[0].all()
    for field in (out.estimates_m, out.covariances_m2, out.ess):
        assert np.isfinite(field).all()


def test_non_finite_likelihood_falls_back_to_prediction():
    truth, observations = _linear_gaussian_data()

    def broken(k, positions):
        value = _gaussian_log_likelihood(observations)(k, positions)
        if k == 5:
            value[:, 0] = np.nan
        return value

    spec = FilterSpec(particles=500, process_noise_m=Q_M, prior_std_m=P0_M)
    out = _filter_linear(truth[0], spec, broken, np.inf)
    assert out.degenerate[5, 0] and not out.degenerate[5, 1]
    assert np.isfinite(out.estimates_m).all()
    assert LOG_UNDERFLOW < -700


@pytest.mark.parametrize("method", sorted(m for m in FILTERS if m in {"bootstrap", "sis"}))
def test_particle_methods_honour_the_interface(method):
    """Shapes, finiteness, ESS bounds and progress/observer hooks."""
    rng = np.random.default_rng(0)
    problem = TrackingProblem.of_bearings(
        bearings_rad=rng.uniform(-np.pi, np.pi, (12, 2, 3)),
        cameras_m=np.array([[0.0, 10.0], [10.0, 0.0], [-10.0, -10.0]]),
        noise_std_rad=np.full(3, 0.02),
        prior_mean_m=np.zeros((2, 2)),
        frame_period_s=0.01,
    )
    seen, progress = [], []
    hooks = FilterHooks(
        progress=lambda d, t: progress.append((d, t)),
        observers=(lambda k, p, w: seen.append((k, p.shape, w.sum(0))),),
    )
    spec = FilterSpec(method=method, particles=300)
    out = FILTERS[method](problem, spec, np.random.default_rng(1), hooks)
    assert out.estimates_m.shape == (12, 2, 2) and out.covariances_m2.shape == (12, 2, 2, 2)
    assert out.ess.shape == out.resampled.shape == out.degenerate.shape == (12, 2)
    assert np.all((out.ess >= 1 - 1e-9) & (out.ess <= 300 + 1e-9))
    assert progress == [(k + 1, 12) for k in range(12)]
    assert [k for k, _, _ in seen] == list(range(12))
    assert all(shape == (300, 2, 2) and np.allclose(total, 1) for _, shape, total in seen)


@pytest.mark.parametrize("ess_fraction", [np.inf, 0.5])
def test_propagation_in_the_resampling_gather_changes_nothing(ess_fraction):
    """A random walk's next propagation done in the resampling's gather (``MarkerClouds
    .walk_ahead``) against the separate propagation: the same outputs bit for bit, and the
    Generator left in the same state (nothing drawn for a frame after the last)."""
    truth, observations = _linear_gaussian_data()
    spec = FilterSpec(particles=300, process_noise_m=Q_M, prior_std_m=P0_M)
    runs = []
    for ahead in (True, False):
        rng = np.random.default_rng(3)
        cloud = MarkerClouds(
            _problem(truth[0]), spec, rng, ess_fraction,
            log_likelihood=_gaussian_log_likelihood(observations),
        )
        assert cloud.walk_ahead is not None
        if not ahead:
            cloud.walk_ahead = None
        out = run_clouds([cloud], _problem(truth[0]), FilterHooks())
        runs.append((out, rng.bit_generator.state))
    (fused, fused_state), (plain, plain_state) = runs
    assert plain.resampled.sum() > 0 and (ess_fraction == np.inf) == plain.resampled.all()
    for field in ("estimates_m", "covariances_m2", "ess", "resampled", "degenerate"):
        np.testing.assert_array_equal(getattr(fused, field), getattr(plain, field))
    assert fused_state == plain_state
