"""The Kalman family in 3D: an exact Kalman filter / RTS smoother as the oracle on a linear
3D sensor (cameras that measure the position itself), and the EKF on a near-linear pinhole
scene against the posterior Cramer-Rao bound by Monte Carlo."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.motion_models import motion_model_of
from engine.pcrb import sensor_pcrb_series_mm
from engine.sensors import PinholeCamera
from engine.sensors.base import PositionFixes
from engine.sensors.pinhole import look_at_rotation
from engine.smoothing import filter_and_smooth
from engine.spec import FilterSpec, method_fields

D = 3


@dataclass(frozen=True)
class PositionSensor:
    """C "cameras" that each measure the 3D position itself: z_c = x + v_c, v_c ~ N(0,
    sigma_c^2 I_3) (a linear Gaussian sensor; ``measurement_shape`` (3,))."""

    kind: ClassVar[str] = "position"
    measurement_shape: ClassVar[tuple[int, ...]] = (D,)
    measurement_name: ClassVar[str] = "positions_m"
    noise_std_m: np.ndarray

    @classmethod
    def from_specs(cls, cameras: object, default_noise: float | None) -> PositionSensor:
        raise NotImplementedError

    @property
    def positions_m(self) -> np.ndarray:
        return np.zeros((self.cameras, D))

    @property
    def dimension(self) -> int:
        return D

    @property
    def cameras(self) -> int:
        return int(self.noise_std_m.shape[0])

    @property
    def noise_std(self) -> np.ndarray:
        return self.noise_std_m

    def project(self, points_m: np.ndarray) -> np.ndarray:
        return np.repeat(points_m[..., None, :], self.cameras, axis=-2)

    def jacobian(self, points_m: np.ndarray) -> np.ndarray:
        shape = (*points_m.shape[:-1], self.cameras, D, D)
        return np.broadcast_to(np.eye(D), shape).copy()

    def singular(self, points_m: np.ndarray) -> np.ndarray:
        return np.zeros((*points_m.shape[:-1], self.cameras), dtype=bool)

    def visible(self, points_m: np.ndarray) -> np.ndarray:
        return ~self.singular(points_m)

    def residual(self, measured: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        return measured - predicted

    def sample_mean(self, samples: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return np.einsum("i,mi...->m...", weights, samples)

    def log_likelihood(self, positions_m: np.ndarray, measured: np.ndarray) -> np.ndarray:
        r = (measured - positions_m[..., None, :]) / self.noise_std_m[:, None]
        return -0.5 * np.nansum(r**2, axis=(-2, -1))

    def triangulate(self, measured: np.ndarray) -> np.ndarray:
        """The precision-weighted mean of the cameras that measured the point (NaN: none)."""
        seen = ~np.isnan(measured).any(axis=-1)
        w = np.where(seen, 1.0 / self.noise_std_m**2, 0.0)
        total = w.sum(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.einsum("tmc,tmcd->tmd", w, np.nan_to_num(measured)) / total[..., None]
        return np.where(total[..., None] > 0, mean, np.nan)

    def position_fixes(self, measured: np.ndarray) -> PositionFixes:
        return PositionFixes.of_triangulation(self, measured)


def _linear_problem(seed: int, frames: int = 40, markers: int = 3):
    """Random-walk truth, three position cameras with different noise, random occlusions
    (frames seen by one camera and by none included)."""
    rng = np.random.default_rng(seed)
    sigma = np.array([0.02, 0.05, 0.03])
    truth = np.cumsum(0.03 * rng.standard_normal((frames, markers, D)), axis=0)
    z = truth[:, :, None, :] + sigma[:, None] * rng.standard_normal((frames, markers, 3, D))
    hidden = rng.random((frames, markers, 3)) < 0.4
    hidden[5:9, 0] = True  # marker 1 unseen for 4 frames
    z[hidden] = np.nan
    prior = truth[0] + 0.05 * rng.standard_normal((markers, D))
    return TrackingProblem(PositionSensor(sigma), z, prior, 0.01)


def _exact_kalman(problem: TrackingProblem, F, Q, P0):
    """Per marker, the textbook KF on the stacked observed rows (H = [I 0] per camera), then
    RTS: filtered and smoothed means / covariances of the full state."""
    frames, markers, _ = problem.shape
    n = F.shape[0]
    sigma = problem.sensor.noise_std
    xs, Ps = np.zeros((frames, markers, n)), np.zeros((frames, markers, n, n))
    sx, sP = np.zeros_like(xs), np.zeros_like(Ps)
    for m in range(markers):
        x = np.zeros(n)
        x[:D] = problem.prior_mean_m[m]
        P = P0.copy()
        preds = []
        for k in range(frames):
            if k > 0:
                x, P = F @ x, F @ P @ F.T + Q
            preds.append((x, P))
            seen = ~np.isnan(problem.measured[k, m]).any(axis=-1)
            if seen.any():
                H = np.zeros((D * seen.sum(), n))
                H[:, :D] = np.tile(np.eye(D), (seen.sum(), 1))
                R = np.diag(np.repeat(sigma[seen] ** 2, D))
                y = problem.measured[k, m, seen].reshape(-1) - H @ x
                S = H @ P @ H.T + R
                K = P @ H.T @ np.linalg.inv(S)
                x = x + K @ y
                P = (np.eye(n) - K @ H) @ P
            xs[k, m], Ps[k, m] = x, P
        sx[-1, m], sP[-1, m] = xs[-1, m], Ps[-1, m]
        for k in range(frames - 2, -1, -1):
            x_pred, P_pred = preds[k + 1]
            G = Ps[k, m] @ F.T @ np.linalg.inv(P_pred)
            sx[k, m] = xs[k, m] + G @ (sx[k + 1, m] - x_pred)
            sP[k, m] = Ps[k, m] + G @ (sP[k + 1, m] - P_pred) @ G.T
    return xs, Ps, sx, sP


@pytest.mark.parametrize("method", ["kf", "ekf", "iekf", "ukf"])
@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity", "ornstein_uhlenbeck"])
def test_kalman_family_is_the_exact_kalman_filter_on_a_linear_3d_sensor(method, motion):
    problem = _linear_problem(seed=1)
    spec = FilterSpec.model_validate(method_fields({
        "method": method, "motion_model": motion, "process_noise_m": 0.03,
        "accel_noise_m_s2": 40.0, "prior_velocity_std_m_s": 2.0, "prior_std_m": 0.05,
        "velocity_std_m_s": 1.5, "velocity_time_constant_s": 0.2, "smoother": "rts",
    }))
    model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
    assert model.state_dim == (D if motion == "random_walk" else 2 * D)
    F, Q = model.transition(), model.process_covariance()
    x, P, sx, sP = _exact_kalman(problem, F, Q, model.prior_covariance(spec.prior_std_m))
    out, smoothed, _, _ = filter_and_smooth(
        problem, spec, np.random.default_rng(0), FilterHooks()
    )
    rtol = 1e-6 if method == "ukf" else 1e-9  # the UKF's tiny sigma spread costs digits
    scale = np.abs(x[..., :D]).max()
    np.testing.assert_allclose(out.estimates_m, x[..., :D], rtol=0, atol=rtol * scale)
    var = np.abs(P[..., :D, :D]).max()
    np.testing.assert_allclose(out.covariances_m2, P[..., :D, :D], rtol=0, atol=10 * rtol * var)
    np.testing.assert_allclose(smoothed.estimates_m, sx[..., :D], rtol=0, atol=rtol * scale)
    np.testing.assert_allclose(smoothed.covariances_m2, sP[..., :D, :D], rtol=0,
                               atol=10 * rtol * var)
    assert not out.degenerate.any()


def test_the_oracle_comparison_discriminates():
    """A filter with the wrong noise differs from the oracle far beyond the tolerance."""
    problem = _linear_problem(seed=2)
    wrong = TrackingProblem(PositionSensor(problem.sensor.noise_std * 1.5), problem.measured,
                            problem.prior_mean_m, problem.frame_period_s)
    spec = FilterSpec.model_validate(method_fields({"method": "ekf", "process_noise_m": 0.03,
                                                    "prior_std_m": 0.05}))
    model = motion_model_of(spec, problem.frame_period_s, D)
    x, _, _, _ = _exact_kalman(problem, model.transition(), model.process_covariance(),
                               model.prior_covariance(spec.prior_std_m))
    out = FILTERS["ekf"](wrong, spec, np.random.default_rng(0), FilterHooks())
    assert np.abs(out.estimates_m - x).max() > 1e-4


def _ring_of_pinholes(cameras: int, radius_m: float, height_m: float, noise_px: float):
    """Cameras on a ring looking at the origin (1000 x 1000 px, focal 1000 px)."""
    angles = 2 * np.pi * np.arange(cameras) / cameras
    positions = np.stack([radius_m * np.cos(angles), radius_m * np.sin(angles),
                          np.full(cameras, height_m)], axis=-1)
    rotations = np.array([look_at_rotation(p, np.zeros(3), np.array([0.0, 0.0, 1.0]))
                          for p in positions])
    return PinholeCamera(
        rotation=rotations,
        translation_m=-np.einsum("cij,cj->ci", rotations, positions),
        focal_px=np.full((cameras, 2), 1000.0),
        principal_point_px=np.full((cameras, 2), 500.0),
        image_size_px=np.full((cameras, 2), 1000.0),
        distortion=np.zeros((cameras, 5)),
        noise_std_px=np.full(cameras, noise_px),
        max_range_m=np.full(cameras, np.inf),
    )


def test_ekf_on_a_near_linear_pinhole_scene_attains_the_pcrb():
    """Markers random-walking near the centre of a ring of 4 far pinhole cameras (the
    projection is nearly linear over the posterior's spread): the EKF's mean squared error,
    averaged over 300 independent markers (a Monte Carlo of the filter), equals the PCRB of
    the same trajectories (``engine.pcrb``, from the pinhole Jacobian) within the Monte
    Carlo's spread, frame by frame and over the run; a camera sees a marker alone in some
    frames (the other three occluded)."""
    rng = np.random.default_rng(7)
    frames, markers, step_m, prior_std_m = 30, 300, 0.01, 0.02
    sensor = _ring_of_pinholes(4, 20.0, 5.0, 0.5)
    truth = np.cumsum(step_m * rng.standard_normal((frames, markers, D)), axis=0)
    prior = truth[0] + prior_std_m * rng.standard_normal((markers, D))
    visible = rng.random((frames, markers, 4)) < 0.8
    visible[10:14, :50] = [True, False, False, False]  # one camera alone for 4 frames
    z = sensor.project(truth)
    z = z + sensor.noise_std_px[:, None] * rng.standard_normal(z.shape)
    z[~visible] = np.nan
    problem = TrackingProblem(sensor, z, prior, 0.01)
    spec = FilterSpec.model_validate(method_fields({
        "method": "ekf", "process_noise_m": step_m, "prior_std_m": prior_std_m,
    }))
    out = FILTERS["ekf"](problem, spec, np.random.default_rng(0), FilterHooks())
    model = motion_model_of(spec, 0.01, D)
    bound_mm, _ = sensor_pcrb_series_mm(truth, sensor, visible, model.transition(),
                                        model.process_covariance(),
                                        model.prior_covariance(prior_std_m))
    # The prior above is drawn from N(truth_0, prior_std^2): the PCRB's prior term.
    squared_mm2 = 1e6 * np.sum((out.estimates_m - truth) ** 2, axis=-1)  # (T, M)
    mse_mm2, bound_mm2 = squared_mm2.mean(axis=1), (bound_mm**2).mean(axis=1)
    # Per frame: a mean of 300 scaled chi-square(3)-like terms, relative std ~ sqrt(2/3/300)
    ratio = mse_mm2 / bound_mm2
    assert np.all(np.abs(ratio - 1) < 5 * np.sqrt(2 / 3 / markers) + 0.02), ratio
    overall = squared_mm2.mean() / (bound_mm**2).mean()
    assert abs(overall - 1) < 0.05, overall
    lonely = squared_mm2[10:14, :50].mean() / (bound_mm[10:14, :50] ** 2).mean()
    assert abs(lonely - 1) < 0.25, lonely  # one camera: a ray, the prediction fills the rest


def test_consistency_nis_leaves_out_a_camera_the_mean_is_behind():
    """A diverged estimate behind a pinhole camera that measured the marker: that camera's
    rows cannot be predicted (NaN Jacobian) and add nothing; the others' NIS is unchanged."""
    from engine.consistency import sensor_nis

    sensor = _ring_of_pinholes(4, 20.0, 5.0, 0.5)
    truth = np.zeros((1, D))
    z = sensor.project(truth)
    behind = np.array([[30.0, 0.0, 5.0]])  # beyond camera 1 (at (20, 0, 5), looking inwards)
    assert np.isnan(sensor.jacobian(behind)[0, 0]).any()
    cov = np.eye(D)[None] * 0.01
    nis, dof = sensor_nis(behind, cov, z, sensor)
    others = PinholeCamera(**{
        name: getattr(sensor, name)[1:] for name in (
            "rotation", "translation_m", "focal_px", "principal_point_px", "image_size_px",
            "distortion", "noise_std_px", "max_range_m")
    })
    expected, expected_dof = sensor_nis(behind, cov, z[:, 1:], others)
    assert dof == expected_dof == 6 and np.isfinite(nis)
    assert nis == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_a_prediction_behind_every_measuring_camera_restarts_at_the_fix(method):
    """A marker whose prediction has drifted behind the cameras that measure it can never be
    updated (no camera can linearise there): the filter restarts it at the frame's
    triangulation, flags the frame, and tracks it again."""
    sensor = _ring_of_pinholes(4, 20.0, 5.0, 0.5)
    frames = 12
    truth = np.zeros((frames, 1, D)) + np.array([0.1, -0.2, 0.3])
    z = sensor.project(truth)
    z = z + 0.5 * np.random.default_rng(3).standard_normal(z.shape)
    far = np.array([[60.0, 60.0, 15.0]])  # behind cameras 0 and 1, the only ones that see
    z[:, :, 2:] = np.nan
    z[:6, :, 1] = np.nan  # frames 0-5: camera 0 alone (no fix); then both: a fix
    problem = TrackingProblem(sensor, z, far, 0.01)
    spec = FilterSpec.model_validate(method_fields({
        "method": method, "process_noise_m": 0.01, "prior_std_m": 0.05,
    }))
    out = FILTERS[method](problem, spec, np.random.default_rng(0), FilterHooks())
    assert out.degenerate[6, 0] and not out.degenerate[7:].any()  # restarted at the fix
    assert np.linalg.norm(out.estimates_m[5, 0] - far[0]) < 1.0  # stuck until then
    error_m = np.linalg.norm(out.estimates_m[6:, 0] - truth[6:, 0], axis=-1)
    assert error_m.max() < 0.05  # two cameras at 20 m, 0.5 px: about 1 cm
