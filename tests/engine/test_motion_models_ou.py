"""The integrated Ornstein-Uhlenbeck velocity model against the SDE it discretises:
dv = -k v dt + sqrt(q) dW, dp = v dt (Van Loan's matrix exponential as the oracle)."""

import itertools

import numpy as np
import pytest
from scipy.linalg import expm

from engine.motion_models import (
    MOTION_MODELS,
    ConstantVelocity,
    OrnsteinUhlenbeck,
    continuous_white_acceleration,
    motion_model_of,
)
from engine.spec import FilterSpec


def _van_loan(k: float, q: float, dt: float, dimension: int) -> tuple[np.ndarray, np.ndarray]:
    """F = exp(A dt) and Q = int_0^dt exp(A s) G q Gᵀ exp(Aᵀ s) ds of the per-axis SDE, by
    Van Loan's method (expm of [[-A, G q Gᵀ], [0, Aᵀ]] dt), kron I_D."""
    A = np.array([[0.0, 1.0], [0.0, -k]])
    W = np.array([[0.0, 0.0], [0.0, q]])
    big = np.zeros((4, 4))
    big[:2, :2], big[:2, 2:], big[2:, 2:] = -A, W, A.T
    E = expm(big * dt)
    F = expm(A * dt)  # E[2:, 2:].T, but alone: exp(+k dt) in E's other block costs precision
    Q = F @ E[:2, 2:]
    eye = np.eye(dimension)
    return np.kron(F, eye), np.kron(0.5 * (Q + Q.T), eye)


@pytest.mark.parametrize("dimension", [2, 3])
@pytest.mark.parametrize(("tau", "sigma", "dt"), [
    (0.1, 1.5, 0.01), (0.3, 0.4, 0.02), (3.0, 2.0, 0.005), (0.004, 3.0, 0.01),
    (1e4, 0.5, 1.0), (0.05, 1.0, 0.5),
])
def test_transition_and_process_covariance_are_the_sdes_exact_discretisation(
    dimension, tau, sigma, dt
):
    model = OrnsteinUhlenbeck(sigma, tau, dt, dimension=dimension)
    k = 1.0 / tau
    F, Q = _van_loan(k, 2.0 * k * sigma**2, dt, dimension)
    assert model.state_dim == 2 * dimension
    np.testing.assert_allclose(model.transition(), F, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(model.process_covariance(), Q, rtol=1e-7,
                               atol=1e-12 * np.abs(Q).max())
    np.testing.assert_array_equal(model.backward_covariance(), model.process_covariance())
    assert np.linalg.eigvalsh(model.process_covariance())[0] > 0  # a density


def test_stationary_velocity_variance_is_sigma_squared():
    """Over many time constants the velocity forgets its start: variance sigma_v^2, and the
    position's variance grows linearly (2 sigma_v^2 tau per second), not as t^3."""
    sigma, tau, dt = 1.3, 0.2, 0.01
    model = OrnsteinUhlenbeck(sigma, tau, dt, dimension=3)
    F, Q = model.transition(), model.process_covariance()
    P = np.zeros((6, 6))
    variances = []
    for _ in range(2000):  # 20 s
        P = F @ P @ F.T + Q
        variances.append(P[0, 0])
    np.testing.assert_allclose(P[3, 3], sigma**2, rtol=1e-6)
    slope = (variances[-1] - variances[-1001]) / (1000 * dt)
    np.testing.assert_allclose(slope, 2 * sigma**2 * tau, rtol=1e-6)


@pytest.mark.parametrize("dt", [0.005, 0.02])
def test_slow_reversion_tends_to_the_continuous_white_acceleration_model(dt):
    """k -> 0 at fixed q = 2 k sigma^2: F -> CV's F, Q -> q [[dt^3/3, dt^2/2], [dt^2/2, dt]]."""
    q = 40.0**2 * dt  # CV's continuous noise of a 40 m/s^2 per-frame acceleration
    cv = ConstantVelocity(40.0, dt, 1.0, dimension=3)
    expected_q = continuous_white_acceleration(np.full(3, q / dt), dt)
    errors = []
    for tau in (1e1, 1e2, 1e3, 1e4):
        sigma = np.sqrt(q * tau / 2)
        model = OrnsteinUhlenbeck(float(sigma), tau, dt, dimension=3)
        errors.append(np.abs(model.process_covariance() - expected_q).max()
                      / np.abs(expected_q).max())
        np.testing.assert_allclose(model.transition(), cv.transition(), atol=2 * dt / tau)
    assert errors[-1] < 1e-5
    assert all(b < a for a, b in itertools.pairwise(errors))  # converging


def test_registry_builds_it_from_the_spec_fields():
    assert "ornstein_uhlenbeck" in MOTION_MODELS
    spec = FilterSpec(motion_model="ornstein_uhlenbeck", velocity_std_m_s=0.7,
                      velocity_time_constant_s=0.5)
    model = motion_model_of(spec, 0.01, 3)
    assert model == OrnsteinUhlenbeck(0.7, 0.5, 0.01, 3)
    # The prior velocity is the stationary law N(0, sigma_v^2), not the constant-velocity
    # models' prior_velocity_std_m_s
    np.testing.assert_allclose(np.diag(model.prior_covariance(0.05)),
                               [0.05**2] * 3 + [0.7**2] * 3)


def test_the_prior_is_the_stationary_law_so_an_unseen_marker_stays_put():
    """Started from the stationary law, the state's covariance is the same at every frame
    (velocity block sigma_v^2, position variance growing like 2 sigma_v^2 tau t): a marker
    no camera sees does not pick up a velocity the model does not allow."""
    sigma, tau, dt = 0.3, 1.0, 0.02
    model = OrnsteinUhlenbeck(sigma, tau, dt, dimension=3)
    F, Q = model.transition(), model.process_covariance()
    P = model.prior_covariance(0.0)
    for _ in range(50):
        P = F @ P @ F.T + Q
        np.testing.assert_allclose(np.diag(P)[3:], sigma**2, rtol=1e-12)
    # 1 s from an exact position: below 2 sigma^2 tau t = 0.18 m^2 (the t^3 start of the
    # integrated velocity), far below a 10 m/s prior's 100 m^2
    assert P[0, 0] < 2 * sigma**2 * tau * 1.0


@pytest.mark.parametrize("field", ["velocity_std_m_s", "velocity_time_constant_s"])
@pytest.mark.parametrize("value", [0.0, -1.0, 1e9])
def test_spec_rejects_levels_out_of_range(field, value):
    with pytest.raises(ValueError, match=field):
        FilterSpec(motion_model="ornstein_uhlenbeck", **{field: value})
