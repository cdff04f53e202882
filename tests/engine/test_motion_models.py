"""Every motion model's sampler agrees with its own linear-Gaussian matrices."""

import numpy as np
import pytest

from engine.motion_models import MOTION_MODELS
from engine.spec import FilterSpec


def _assert_covariance_close(empirical, expected, tolerance=0.03):
    """Entry-wise within ``tolerance`` of sqrt(S_ii S_jj) (a correlation-scale comparison)."""
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    assert np.all(np.abs(empirical - expected) <= tolerance * scale), (empirical, expected)


@pytest.mark.parametrize("name", sorted(MOTION_MODELS))
def test_propagate_matches_transition_and_process_covariance(name):
    spec = FilterSpec(motion_model=name, process_noise_m=0.1, accel_noise_m_s2=40.0)
    model = MOTION_MODELS[name](spec, 0.01)
    d = model.state_dim
    assert model.transition().shape == model.process_covariance().shape == (d, d)
    rng = np.random.default_rng(0)
    start = rng.standard_normal((1, 2, d))
    states = np.repeat(start, 200_000, axis=0)
    moved = model.propagate(states.copy(), rng)
    expected_mean = start[0] @ model.transition().T
    np.testing.assert_allclose(moved.mean(axis=0), expected_mean, atol=5e-3)
    for m in range(2):
        _assert_covariance_close(np.cov(moved[:, m].T), model.process_covariance())


@pytest.mark.parametrize("name", sorted(MOTION_MODELS))
def test_prior_matches_prior_covariance(name):
    model = MOTION_MODELS[name](FilterSpec(motion_model=name), 0.005)
    mean = np.array([[1.0, 2.0], [-3.0, 0.5]])
    states = model.sample_prior(mean, 0.05, 100_000, np.random.default_rng(1))
    assert states.shape == (100_000, 2, model.state_dim)
    np.testing.assert_allclose(states[..., :2].mean(axis=0), mean, atol=2e-3)
    _assert_covariance_close(np.cov(states[:, 0].T), model.prior_covariance(0.05))
