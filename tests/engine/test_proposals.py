"""The linearised optimal proposal (engine.filters.proposals) against exact oracles: the Kalman
filter on a linear-Gaussian problem (where the proposal is the optimal one, exactly), and the
EKF's update for a nonlinear sensor (the same linearisation)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.extended import iterated_update
from engine.filters.proposals import GaussianStep, LinearizedProposal
from engine.motion_models import ConstantVelocity
from engine.sensors import BearingCamera
from engine.sensors.pinhole import PinholeCamera, look_at_rotation
from engine.spec import FilterSpec


@dataclass(frozen=True)
class PositionSensor:
    """One 'camera' that measures the position itself: z = x + v, v ~ N(0, sigma^2 I_D)
    (C = 1, Z = (D,)): the linear-Gaussian oracle's measurement as a Sensor."""

    kind: ClassVar[str] = "position"
    measurement_shape: ClassVar[tuple[int, ...]] = (0,)  # (D,) in fact; unused here

    sigma_m: float
    dim: int

    @property
    def positions_m(self) -> np.ndarray:
        return np.zeros((1, self.dim))

    @property
    def dimension(self) -> int:
        return self.dim

    @property
    def cameras(self) -> int:
        return 1

    @property
    def noise_std(self) -> np.ndarray:
        return np.array([self.sigma_m])

    def project(self, points_m: np.ndarray) -> np.ndarray:
        return np.asarray(points_m)[..., None, :]

    def jacobian(self, points_m: np.ndarray) -> np.ndarray:
        shape = (*np.shape(points_m)[:-1], 1, self.dim, self.dim)
        return np.broadcast_to(np.eye(self.dim), shape).copy()

    def singular(self, points_m: np.ndarray) -> np.ndarray:
        return np.zeros((*np.shape(points_m)[:-1], 1), dtype=bool)

    def visible(self, points_m: np.ndarray) -> np.ndarray:
        return np.ones((*np.shape(points_m)[:-1], 1), dtype=bool)

    def residual(self, measured: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        return np.asarray(measured - predicted)

    def sample_mean(self, samples: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return np.einsum("s,msc...->mc...", weights, samples)

    def log_likelihood(self, positions_m: np.ndarray, measured: np.ndarray) -> np.ndarray:
        r = np.nan_to_num(measured[None, :, 0] - positions_m)
        return np.asarray(-0.5 * np.sum(r**2, axis=-1) / self.sigma_m**2)


class BasisDraws:
    """A stand-in Generator whose normals are 0 for particle 0 and the unit vectors e_j for
    particles 1..D: the draws then give the proposal's mean and covariance exactly."""

    def standard_normal(self, shape: tuple[int, ...]) -> np.ndarray:
        n, _, d = shape
        out = np.zeros(shape)
        for j in range(min(d, n - 1)):
            out[j + 1, :, j] = 1.0
        return out


def _mean_and_cov(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From BasisDraws' draws ``(D + 1, M, D)``: the mean ``(M, D)`` and covariance
    ``(M, D, D)`` (L^{-T} e_j are the columns of a square root)."""
    mean = positions[0]
    roots = positions[1:] - mean  # (D, M, D): row j is column j of L^{-T}
    return mean, np.einsum("jmp,jmq->mpq", roots, roots)


def _log_normal(r: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(r; 0, cov) for residuals ``(..., K)`` and covariances ``(..., K, K)``."""
    _, log_det = np.linalg.slogdet(cov)
    quad = np.einsum("...i,...i->...", r, np.linalg.solve(cov, r[..., None])[..., 0])
    return -0.5 * (quad + log_det + r.shape[-1] * np.log(2 * np.pi))


@pytest.mark.parametrize("linearization", ["particle", "mean"])
def test_linear_gaussian_step_is_the_kalman_update(linearization):
    """Random-walk prior around each particle's own prediction, z = x + v: each particle's
    proposal is the Kalman posterior N(x + K (z - x), (I - K) Q) and its increment the exact
    predictive likelihood log N(z; x, Q + R) (up to -1/2 log det 2 pi R)."""
    rng = np.random.default_rng(3)
    d, markers, sigma, q = 3, 4, 0.002, 0.01
    sensor = PositionSensor(sigma, d)
    proposal = LinearizedProposal.of(sensor, np.eye(d), q**2 * np.eye(d), linearization)
    previous = rng.normal(0.0, 0.02, (d + 1, markers, d))
    previous[:] = previous[:1]  # the same predicted mean for every draw of the oracle
    z = rng.normal(0.0, 0.02, (markers, 1, d))
    z[3] = np.nan  # marker 3 unseen: the prior, zero increment
    weights = np.full((d + 1, markers), 1.0 / (d + 1))
    states, increments = proposal.propose(previous, weights, z, BasisDraws())
    mean, cov = _mean_and_cov(states)
    gain = q**2 / (q**2 + sigma**2)
    x = previous[0]
    np.testing.assert_allclose(mean[:3], x[:3] + gain * (z[:3, 0] - x[:3]), atol=1e-12)
    np.testing.assert_allclose(cov[:3], np.broadcast_to((1 - gain) * q**2 * np.eye(d),
                                                         (3, d, d)), rtol=1e-9)
    np.testing.assert_allclose(mean[3], x[3], atol=1e-15)
    np.testing.assert_allclose(cov[3], q**2 * np.eye(d), rtol=1e-9)
    exact = _log_normal(z[:3, 0] - x[:3], (q**2 + sigma**2) * np.eye(d))
    constant = -0.5 * d * np.log(2 * np.pi * sigma**2)
    np.testing.assert_allclose(increments[0, :3], exact - constant, rtol=1e-10)
    np.testing.assert_allclose(increments[:, 3], 0.0, atol=1e-9)


def test_increments_rank_particles_by_their_predictive_likelihood():
    """Particles at different predictions: the increments differ as log N(z; x_i, Q + R) does
    (the oracle of each particle's weight), with either linearisation for a linear sensor."""
    rng = np.random.default_rng(4)
    d, n, markers, sigma, q = 2, 50, 3, 0.001, 0.005
    sensor = PositionSensor(sigma, d)
    previous = rng.normal(0.0, 0.01, (n, markers, d))
    z = rng.normal(0.0, 0.01, (markers, 1, d))
    weights = rng.dirichlet(np.ones(n), markers).T
    exact = _log_normal(z[None, :, 0] - previous, (q**2 + sigma**2) * np.eye(d))
    for linearization in ("particle", "mean"):
        proposal = LinearizedProposal.of(sensor, np.eye(d), q**2 * np.eye(d), linearization)
        _, increments = proposal.propose(previous, weights, z, np.random.default_rng(0))
        np.testing.assert_allclose(
            increments - increments[:1], exact - exact[:1], rtol=1e-9, atol=1e-9
        )


@pytest.mark.parametrize("linearization", ["particle", "mean"])
def test_bearing_step_is_the_ekf_update(linearization):
    """A nonlinear sensor (3 bearing cameras): linearised at each particle's prediction, the
    proposal's mean and covariance are the EKF's update of N(x̄, Q) (``iterated_update``, 1
    iteration); linearised by Gauss-Newton from the mean prediction ("mean"), the iterated
    EKF's; the increment is log N(ν; 0, H Q H^T + R) at that point, up to -1/2 log det 2 pi R
    (ν = z - h(x̂) - H (x̄ - x̂))."""
    cameras = np.array([[0.0, 10.0], [10.0, 0.0], [-8.0, -6.0]])
    noise = np.array([0.002, 0.003, 0.004])
    sensor = BearingCamera(positions_m=cameras, noise_std_rad=noise)
    rng = np.random.default_rng(5)
    x_pred = rng.normal(0.0, 1.0, (2, 2))
    truth = x_pred + rng.normal(0.0, 0.02, (2, 2))
    z = sensor.project(truth) + noise * rng.standard_normal((2, 3))
    z[1, 2] = np.nan  # camera 2 does not see marker 1
    q_cov = 0.02**2 * np.eye(2)
    iterations, tolerance = (1, 1e-9) if linearization == "particle" else (10, 1e-9)
    ekf_x, ekf_p, degenerate = iterated_update(
        x_pred, np.broadcast_to(q_cov, (2, 2, 2)).copy(), z, sensor, iterations, tolerance
    )
    assert not degenerate.any()
    proposal = LinearizedProposal.of(sensor, np.eye(2), q_cov, linearization, 10, 1e-9)
    previous = np.broadcast_to(x_pred, (3, 2, 2)).copy()
    states, increments = proposal.propose(previous, np.full((3, 2), 1 / 3), z, BasisDraws())
    mean, cov = _mean_and_cov(states)
    # The iterated EKF freezes a converged marker; the proposal iterates all until all have
    # converged: the same point to well within the tolerance.
    np.testing.assert_allclose(mean, ekf_x, atol=1e-12 if iterations == 1 else 1e-10)
    np.testing.assert_allclose(cov, ekf_p, rtol=1e-8)
    # "mean" converged: the point of its last linearisation is the mean, to the tolerance
    point = x_pred if linearization == "particle" else mean
    H = sensor.jacobian(point)  # (M, C, 2)
    for m, seen in enumerate([slice(0, 3), slice(0, 2)]):
        h = H[m, seen]
        nu = sensor.residual(z[m, seen], sensor.project(point)[m, seen]) - h @ (
            x_pred[m] - point[m]
        )
        s = h @ q_cov @ h.T + np.diag(noise[seen] ** 2)
        constant = -0.5 * np.sum(np.log(2 * np.pi * noise[seen] ** 2))
        assert increments[0, m] == pytest.approx(_log_normal(nu, s) - constant, rel=1e-8)


def test_constant_velocity_draws_follow_the_position():
    """Q of rank D (piecewise-constant white acceleration): the velocity is a deterministic
    function of the drawn position, v = v̄ + (2 / dt) (p - p̄), no draw of its own; the position
    posterior is the Kalman update with Q_pp = sigma_a^2 dt^4 / 4."""
    dt, accel, sigma = 0.01, 30.0, 0.001
    model = ConstantVelocity(accel, dt, 1.0, dimension=3) if _has_dimension() else None
    if model is None:
        pytest.skip("ConstantVelocity has no dimension yet")
    step = GaussianStep.of(model.process_covariance(), 3)
    assert step.conditional_factor is None
    np.testing.assert_allclose(step.gain, (2 / dt) * np.eye(3), rtol=1e-12)
    sensor = PositionSensor(sigma, 3)
    proposal = LinearizedProposal.of(sensor, model.transition(), model.process_covariance())
    rng = np.random.default_rng(6)
    previous = rng.normal(0.0, 0.1, (1, 2, 6)).repeat(4, axis=0)
    z = rng.normal(0.0, 0.01, (2, 1, 3))
    states, _ = proposal.propose(previous, np.full((4, 2), 0.25), z, BasisDraws())
    predicted = previous[0] @ model.transition().T
    np.testing.assert_allclose(
        states[..., 3:] - predicted[:, 3:], (2 / dt) * (states[..., :3] - predicted[:, :3]),
        atol=1e-9,
    )
    q_pp = (accel * dt**2 / 2) ** 2
    gain = q_pp / (q_pp + sigma**2)
    mean, cov = _mean_and_cov(states[..., :3])
    np.testing.assert_allclose(mean, predicted[:, :3] + gain * (z[:, 0] - predicted[:, :3]),
                               atol=1e-12)
    np.testing.assert_allclose(cov, np.broadcast_to((1 - gain) * q_pp * np.eye(3), (2, 3, 3)),
                               rtol=1e-9)


def _has_dimension() -> bool:
    return "dimension" in ConstantVelocity.__dataclass_fields__


def _kalman_random_walk(z, m0, p0, q, r):
    """Exact scalar Kalman filter per coordinate: means and variances ``(T, M, D)``."""
    means, variances = np.empty(z.shape), np.empty(z.shape)
    m, p = m0.copy(), np.full(m0.shape, p0)
    for k in range(z.shape[0]):
        if k > 0:
            p = p + q
        gain = p / (p + r)
        m = m + gain * (z[k] - m)
        p = (1 - gain) * p
        means[k], variances[k] = m, p
    return means, variances


def _filter(problem, method="bootstrap", seed=1, **fields):
    spec = FilterSpec.model_validate({"method": method, **fields})
    return FILTERS[method](problem, spec, np.random.default_rng(seed), FilterHooks())


def test_particle_filter_with_the_proposal_matches_the_kalman_filter():
    """3-D random walk observed with small noise (r = q / 20), through the bootstrap method's
    own step (``MarkerClouds``): with the linearised proposal its mean and variance match the
    exact Kalman filter to their Monte Carlo error with ESS near N (the weights are predictive
    likelihoods N(z; x_i, Q + R) of particles spread like the posterior, about r, far inside
    Q + R); with the bootstrap proposal the ESS collapses."""
    frames, markers, d, q, r, p0 = 40, 2, 3, 0.01, 0.0005, 0.01
    rng = np.random.default_rng(7)
    truth = np.cumsum(q * rng.standard_normal((frames, markers, d)), axis=0)
    z = (truth + r * rng.standard_normal(truth.shape))[:, :, None, :]
    m0 = truth[0] + 0.005
    problem = TrackingProblem(PositionSensor(r, d), z, m0, 0.01)
    n = 2000
    kf_mean, kf_var = _kalman_random_walk(z[:, :, 0], m0, p0**2, q**2, r**2)
    fields = {"particles": n, "process_noise_m": q, "prior_std_m": p0}
    out = _filter(problem, proposal="linearized", **fields)
    standard_error = np.sqrt(kf_var / out.ess[..., None])
    assert np.max(np.abs(out.estimates_m - kf_mean) / standard_error) < 6
    var = np.diagonal(out.covariances_m2, axis1=-2, axis2=-1)
    relative = np.abs(var / kf_var - 1)
    assert np.all(relative <= 6 * np.sqrt(2 / out.ess[..., None])), relative.max()
    assert np.median(out.ess) / n > 0.9
    boot = _filter(problem, proposal="bootstrap", **fields)
    assert np.median(boot.ess) / n < 0.01
    assert np.median(out.ess) > 50 * np.median(boot.ess)


def _bearing_problem():
    rng = np.random.default_rng(0)
    cameras = np.array([[0.0, 10.0], [10.0, 0.0], [-10.0, -10.0]])
    noise = np.full(3, 0.0003)  # 3 mm at 10 m, beside 10 mm steps: the bootstrap's ESS falls
    truth = np.cumsum(0.01 * rng.standard_normal((30, 2, 2)), axis=0)
    sensor = BearingCamera(positions_m=cameras, noise_std_rad=noise)
    z = sensor.project(truth) + noise * rng.standard_normal((30, 2, 3))
    z[10:15, 1, 1:] = np.nan  # marker 1 seen by one camera only for a while
    return TrackingProblem(sensor, z, truth[0], 0.01), truth


@pytest.mark.parametrize("method", ["bootstrap", "sis", "regularized"])
def test_planar_default_is_the_bootstrap_proposal_bit_for_bit(method):
    """'auto' in a planar scene is the bootstrap proposal: the same numbers exactly."""
    problem, _ = _bearing_problem()
    auto = _filter(problem, method, particles=300)
    boot = _filter(problem, method, particles=300, proposal="bootstrap")
    for a, b in zip(
        (auto.estimates_m, auto.covariances_m2, auto.ess, auto.resampled, auto.degenerate),
        (boot.estimates_m, boot.covariances_m2, boot.ess, boot.resampled, boot.degenerate),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("method", ["bootstrap", "sis", "regularized"])
def test_linearized_proposal_on_planar_bearings(method):
    """Chosen explicitly in a planar scene, the proposal tracks as well as the EKF under the
    same model (RMSE within 1.3x) with a far higher ESS than the bootstrap proposal at the
    same particle count, also while one camera only sees a marker."""
    problem, truth = _bearing_problem()
    motion = {"process_noise_m": 0.01, "prior_std_m": 0.01}
    lin = _filter(problem, method, proposal="linearized", particles=300, **motion)
    boot = _filter(problem, method, proposal="bootstrap", particles=300, **motion)
    ekf = _filter(problem, "ekf", **motion)
    assert np.isfinite(lin.estimates_m).all() and not lin.degenerate.any()
    assert _rmse(lin.estimates_m, truth) < 1.3 * _rmse(ekf.estimates_m, truth)
    assert np.median(lin.ess) > 5 * np.median(boot.ess)


def _rmse(estimates, truth):
    return float(np.sqrt(np.mean(np.sum((estimates - truth) ** 2, axis=-1))))


def _lab(cameras=4):
    angles = 2 * np.pi * np.arange(cameras) / cameras
    positions = np.stack([4.5 * np.cos(angles), 4.5 * np.sin(angles),
                          np.full(cameras, 2.6)], axis=-1)
    rotation = look_at_rotation(positions, np.broadcast_to([0.0, 0.0, 0.9], positions.shape))
    return PinholeCamera(
        rotation=rotation, translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=np.full((cameras, 2), 1400.0),
        principal_point_px=np.tile([1024.0, 544.0], (cameras, 1)),
        image_size_px=np.tile([2048.0, 1088.0], (cameras, 1)),
    )


def test_pinhole_default_is_the_linearized_proposal():
    """In 3D 'auto' is the linearised proposal: at 0.3 px and a marker moving 13 mm per frame
    it stays within a few mm of the truth with ESS/N well above 0.2, where the bootstrap
    proposal collapses (ESS/N near 1/N) and loses the marker. A marker seen by one camera
    for 20 frames is only pinned to a ray (its depth drifts as the motion model allows, for
    the EKF too) and is found again as soon as a second camera sees it."""
    sensor = _lab()
    frames, dt = 60, 0.01
    t = np.arange(frames) * dt
    truth = np.stack([np.stack([1.3 * t - 0.4, 0.2 * np.sin(3 * t) + 0.1 * m, 0.9 + 0 * t],
                               axis=-1) for m in range(2)], axis=1)
    rng = np.random.default_rng(2)
    z = sensor.project(truth) + 0.3 * rng.standard_normal((frames, 2, 4, 2))
    z[30:50, 1, 1:] = np.nan
    z[40:45, 0] = np.nan  # marker 0 seen by no camera: drawn from the motion model
    problem = TrackingProblem(sensor, z, truth[0], dt)
    fields = {"particles": 500, "motion_model": "constant_velocity", "accel_noise_m_s2": 30.0,
              "prior_velocity_std_m_s": 2.0, "prior_std_m": 0.01}
    auto = _filter(problem, **fields)
    lin = _filter(problem, proposal="linearized", **fields)
    np.testing.assert_array_equal(auto.estimates_m, lin.estimates_m)
    assert np.isfinite(lin.estimates_m).all() and not lin.degenerate.any()
    ekf = _filter(problem, "ekf", **{k: v for k, v in fields.items() if k != "particles"})
    seen = np.r_[5:30, 55:frames]  # two cameras or more (after the prior's first frames)
    assert _rmse(lin.estimates_m[seen], truth[seen]) < 1.3 * _rmse(ekf.estimates_m[seen],
                                                                    truth[seen])
    error_mm = 1000 * np.linalg.norm(lin.estimates_m - truth, axis=-1)
    assert error_mm[seen].max() < 10
    assert np.median(lin.ess) / 500 > 0.2
    boot = _filter(problem, proposal="bootstrap", **fields)
    assert np.median(boot.ess) / 500 < 0.05
    assert np.median(1000 * np.linalg.norm(boot.estimates_m - truth, axis=-1)) > 3


def test_linearized_proposal_needs_the_sensor():
    """A filter given its own log-likelihood cannot draw from the sensor's proposal."""
    from engine.filters.particle import run_particle_filter

    problem, _ = _bearing_problem()
    spec = FilterSpec.model_validate({"particles": 10, "proposal": "linearized"})
    with pytest.raises(ValueError, match="linearized proposal"):
        run_particle_filter(problem, spec, np.random.default_rng(0), FilterHooks(), np.inf,
                            log_likelihood=lambda k, p: np.zeros(p.shape[:2]))
