"""Every motion model's sampler agrees with its own linear-Gaussian matrices, and its backward
density (what the smoothers evaluate) is a proper one: the one source of F and Q."""

import numpy as np
import pytest

from engine.motion_models import (
    MOTION_MODELS,
    POSE_DIM,
    PoseMotion,
    continuous_white_acceleration,
    pose_motion_of,
)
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


def _models():
    per_marker = [MOTION_MODELS[name](FilterSpec(motion_model=name, accel_noise_m_s2=40.0), 0.01)
                  for name in sorted(MOTION_MODELS)]
    rigid = FilterSpec(method="rigid", accel_noise_m_s2=40.0, angular_accel_noise_rad_s2=7.0)
    return [*per_marker, pose_motion_of(rigid, 0.01), PoseMotion(40.0, 7.0, 0.01, 0.002, 4)]


@pytest.mark.parametrize("model", _models(), ids=lambda m: type(m).__name__)
def test_backward_covariance_is_a_density_with_the_process_velocity_variance(model):
    d = model.state_dim
    Q, Qb = model.process_covariance(), model.backward_covariance()
    assert Q.shape == Qb.shape == model.transition().shape == (d, d)
    np.testing.assert_array_equal(Qb, Qb.T)
    assert np.linalg.eigvalsh(Qb)[0] > 0  # a density even where Q is singular
    if np.linalg.matrix_rank(Q) == d:
        np.testing.assert_array_equal(Qb, Q)  # Q itself where it has a density
    else:  # the continuous white-acceleration form: Q's velocity and cross terms, dt^4/3
        half = (d if d <= 2 * 3 else POSE_DIM) // 2
        np.testing.assert_allclose(Qb[half:2 * half, half:2 * half],
                                   Q[half:2 * half, half:2 * half])
        np.testing.assert_allclose(Qb[:half, half:2 * half], Q[:half, half:2 * half])
        np.testing.assert_allclose(np.diag(Qb)[:half], np.diag(Q)[:half] * 4 / 3)


def test_pose_motion_propagates_as_its_transition_and_process_covariance():
    model = PoseMotion(accel_std_m_s2=40.0, angular_accel_std_rad_s2=7.0, frame_period_s=0.01)
    rng = np.random.default_rng(3)
    start = rng.standard_normal(POSE_DIM)
    poses = np.repeat(start[None], 200_000, axis=0)
    model.advance(poses, model.accelerations(poses.shape[0], rng))
    np.testing.assert_allclose(poses.mean(axis=0), model.transition() @ start, atol=5e-3)
    _assert_covariance_close(np.cov(poses.T), model.process_covariance())


def test_pose_motion_layout_jitter_and_scaling():
    model = PoseMotion(40.0, 7.0, 0.01, layout_jitter_m=0.002, jitter_dim=4)
    assert model.state_dim == POSE_DIM + 4
    F, Q = model.transition(), model.process_covariance()
    np.testing.assert_array_equal(F[POSE_DIM:, POSE_DIM:], np.eye(4))  # the jitter walks
    np.testing.assert_allclose(Q[POSE_DIM:, POSE_DIM:], 0.002**2 * np.eye(4))
    assert not Q[:POSE_DIM, POSE_DIM:].any()
    doubled = model.scaled(2.0, 3.0)
    np.testing.assert_allclose(
        doubled.backward_covariance()[:POSE_DIM, :POSE_DIM],
        continuous_white_acceleration(np.array([80.0**2, 80.0**2, 21.0**2]), 0.01),
    )
