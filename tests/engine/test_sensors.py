"""The measurement-model contract, for every member of ``engine.sensors.SENSORS``: the Jacobian
is the derivative of the projection, the log-likelihood is the Gaussian one written in numpy,
visibility agrees with the projection; and the filters' problem hands out a registry member."""

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from engine.filters.base import TrackingProblem
from engine.filters.extended import iterated_update
from engine.filters.unscented import merwe_weights, unscented_update
from engine.pcrb import measurement_information
from engine.presets import preset_scene
from engine.scene import build_scene
from engine.sensors import SENSORS, BearingCamera, PinholeCamera, Sensor
from engine.sensors.pinhole import look_at_rotation
from engine.spec import SceneSpec


def _bearing_example() -> BearingCamera:
    return BearingCamera(
        positions_m=np.array([[-5.0, -4.0], [6.0, -3.0], [0.5, 7.0]]),
        noise_std_rad=np.array([0.01, 0.02, 0.005]),
        heading_rad=np.array([0.7, 2.4, -1.6]),
        fov_rad=np.array([np.pi / 2, 2 * np.pi, np.pi / 3]),
        max_range_m=np.array([np.inf, 20.0, 9.0]),
    )


def _pinhole_example() -> PinholeCamera:
    """Three pinhole cameras around the +-4 m cube of ``_points``: unequal noise, one with
    Brown-Conrady distortion, one with a range limit; small images, so views are limited."""
    positions = np.array([[10.0, -2.0, 3.0], [-9.0, 4.0, 1.0], [1.0, 11.0, -2.0]])
    up = np.array([0.0, 0.0, 1.0])
    rotations = np.array([look_at_rotation(p, np.zeros(3), up) for p in positions])
    return PinholeCamera(
        rotation=rotations,
        translation_m=-np.einsum("cij,cj->ci", rotations, positions),
        focal_px=np.array([[600.0, 600.0], [500.0, 520.0], [700.0, 700.0]]),
        principal_point_px=np.array([[320.0, 240.0], [330.0, 250.0], [320.0, 240.0]]),
        image_size_px=np.array([[640.0, 480.0]] * 3),
        distortion=np.array([[0.0] * 5, [-0.05, 0.01, 1e-3, -1e-3, 0.0], [0.0] * 5]),
        noise_std_px=np.array([0.3, 0.5, 0.2]),
        max_range_m=np.array([np.inf, np.inf, 13.0]),
    )


EXAMPLES: dict[str, Callable[[], Sensor]] = {
    "bearing": _bearing_example, "pinhole": _pinhole_example,
}
"""A sensor of each registered kind, with cameras of unequal noise and limited views."""


@dataclass(frozen=True)
class PairedBearings:
    """Test-only sensor with two-component measurements (the shape a pixel centroid has):
    camera c is a pair of bearing cameras a_c, b_c of equal noise, z_c = (h_a(x), h_b(x)).
    It is 2C bearing cameras interleaved (a_0, b_0, a_1, b_1, ...), which the filters must
    reproduce: it exercises their handling of a measurement with several components."""

    kind: ClassVar[str] = "paired-bearings"
    measurement_shape: ClassVar[tuple[int, ...]] = (2,)

    a: BearingCamera
    b: BearingCamera

    @property
    def positions_m(self) -> np.ndarray:
        return self.a.positions_m

    @property
    def dimension(self) -> int:
        return 2

    @property
    def cameras(self) -> int:
        return self.a.cameras

    @property
    def noise_std(self) -> np.ndarray:
        return self.a.noise_std_rad

    def project(self, points_m):
        return np.stack([self.a.project(points_m), self.b.project(points_m)], axis=-1)

    def jacobian(self, points_m):
        return np.stack([self.a.jacobian(points_m), self.b.jacobian(points_m)], axis=-2)

    def singular(self, points_m):
        return self.a.singular(points_m) | self.b.singular(points_m)

    def visible(self, points_m):
        return self.a.visible(points_m) & self.b.visible(points_m)

    def residual(self, measured, predicted):
        return self.a.residual(measured, predicted)

    def sample_mean(self, samples, weights):
        return np.stack(
            [self.a.sample_mean(samples[..., j], weights) for j in range(2)], axis=-1
        )

    def log_likelihood(self, positions_m, measured):
        return self.a.log_likelihood(positions_m, measured[..., 0]) + self.b.log_likelihood(
            positions_m, measured[..., 1]
        )

    def interleaved(self) -> BearingCamera:
        """The same 2C cameras as one bearing camera set, rows in the same order."""
        positions = np.stack([self.a.positions_m, self.b.positions_m], axis=1).reshape(-1, 2)
        return BearingCamera(positions_m=positions, noise_std_rad=np.repeat(self.noise_std, 2))


def _paired_example() -> PairedBearings:
    first = _bearing_example()
    second = BearingCamera(
        positions_m=np.array([[7.0, 5.0], [-6.0, 6.5], [1.0, -8.0]]),
        noise_std_rad=first.noise_std_rad,
        heading_rad=np.array([-2.4, 0.0, 1.6]),
        fov_rad=np.full(3, 2 * np.pi),
        max_range_m=np.full(3, np.inf),
    )
    return PairedBearings(first, second)


CONTRACT_CASES: dict[str, Callable[[], Sensor]] = {**EXAMPLES, "paired": _paired_example}
"""Every registered kind, and the test-only two-component sensor."""


def test_every_registered_sensor_has_a_contract_example():
    assert set(EXAMPLES) == set(SENSORS)
    for kind, make in EXAMPLES.items():
        sensor = make()
        assert isinstance(sensor, SENSORS[kind])
        assert sensor.kind == kind


def _points(sensor: Sensor, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """Points ``(*shape, D)`` spread over the scene, none on a camera."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-4.0, 4.0, (*shape, sensor.dimension))


@pytest.fixture(params=sorted(CONTRACT_CASES))
def sensor(request: pytest.FixtureRequest) -> Sensor:
    return CONTRACT_CASES[request.param]()


def test_shapes_follow_the_measurement_shape(sensor: Sensor):
    points = _points(sensor, (7, 4))
    z_shape = (7, 4, sensor.cameras, *sensor.measurement_shape)
    assert sensor.project(points).shape == z_shape
    assert sensor.jacobian(points).shape == (*z_shape, sensor.dimension)
    assert sensor.visible(points).shape == (7, 4, sensor.cameras)
    assert sensor.singular(points).shape == (7, 4, sensor.cameras)
    assert sensor.noise_std.shape == (sensor.cameras,)


def test_jacobian_is_the_derivative_of_the_projection(sensor: Sensor):
    points = _points(sensor, (40,), seed=1)
    J = sensor.jacobian(points)
    step = 1e-6
    for axis in range(sensor.dimension):
        shift = np.zeros(sensor.dimension)
        shift[axis] = step
        # the residual (wrapped for angles) is the difference in the measurement space
        numeric = sensor.residual(sensor.project(points + shift), sensor.project(points - shift))
        numeric = numeric / (2 * step)
        np.testing.assert_allclose(J[..., axis], numeric, rtol=1e-6, atol=1e-8)


def test_log_likelihood_is_the_gaussian_of_the_residuals(sensor: Sensor):
    rng = np.random.default_rng(2)
    truth = _points(sensor, (3,), seed=3)
    z_shape = (3, sensor.cameras, *sensor.measurement_shape)
    std = sensor.noise_std.reshape(sensor.cameras, *[1] * len(sensor.measurement_shape))
    measured = sensor.project(truth) + std * rng.standard_normal(z_shape)
    measured[0, 1] = np.nan  # marker 0 unseen by camera 1
    measured[2] = np.nan  # marker 2 seen by no camera
    particles = truth + 0.3 * rng.standard_normal((50, *truth.shape))
    got = sensor.log_likelihood(particles, measured)
    assert got.shape == (50, 3)
    innovation = sensor.residual(measured, sensor.project(particles)) / std
    expected = -0.5 * np.nansum(
        innovation.reshape(50, 3, sensor.cameras, -1) ** 2, axis=(-2, -1)
    )
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert (got[:, 2] == 0.0).all()


def test_visible_agrees_with_the_projection(sensor: Sensor):
    points = _points(sensor, (500,), seed=4)
    visible = sensor.visible(points)
    projected = sensor.project(points).reshape(500, sensor.cameras, -1)
    assert np.isfinite(projected[visible]).all()
    assert visible.any() and not visible.all()  # the example's views are limited
    on_cameras = sensor.positions_m[:, None, :]  # frame c: the marker sits on camera c
    cameras = np.arange(sensor.cameras)
    assert not sensor.visible(on_cameras)[cameras, 0, cameras].any()
    assert sensor.singular(on_cameras)[cameras, 0, cameras].all()
    undefined = np.isnan(sensor.project(on_cameras)[cameras, 0, cameras])
    assert undefined.reshape(sensor.cameras, -1).any(axis=-1).all()


def test_residual_and_sample_mean_of_equal_measurements(sensor: Sensor):
    points = _points(sensor, (5,), seed=5)
    z = sensor.project(points)
    np.testing.assert_array_equal(sensor.residual(z, z), np.zeros_like(z))
    samples = np.repeat(z[:, None], 3, axis=1)  # (M, S, C, *Z), three equal samples
    np.testing.assert_allclose(sensor.sample_mean(samples, np.full(3, 1 / 3)), z, atol=1e-12)


def test_bearing_views_ranges_and_the_wrap():
    sensor = _bearing_example()
    # camera 0 at (-5, -4) looks along 0.7 rad with a 90 degree field of view
    ahead = sensor.positions_m[0] + 3.0 * np.array([np.cos(0.7), np.sin(0.7)])
    behind = sensor.positions_m[0] - 3.0 * np.array([np.cos(0.7), np.sin(0.7)])
    seen = sensor.visible(np.array([[ahead, behind]]))[0]
    assert seen[0, 0] and not seen[1, 0]
    # camera 2 at (0.5, 7) sees 9 m at most
    far = sensor.positions_m[2] + np.array([0.0, -9.5])
    near = sensor.positions_m[2] + np.array([0.0, -8.5])
    assert not sensor.visible(far[None, None])[0, 0, 2]
    assert sensor.visible(near[None, None])[0, 0, 2]
    # a residual across the +-pi cut is the short way round
    assert sensor.residual(np.array(np.pi - 0.01), np.array(-np.pi + 0.01)) == pytest.approx(-0.02)
    # the bearing sample mean straddling the cut stays at the cut
    samples = np.array([[[np.pi - 0.1], [-np.pi + 0.1]]])
    assert abs(sensor.sample_mean(samples, np.array([0.5, 0.5]))[0, 0]) == pytest.approx(np.pi)


def test_scenes_and_problems_hand_out_registered_sensors():
    scene = build_scene(SceneSpec.model_validate(preset_scene("seed-cube-2-obstacles")))
    assert scene.dimension == 2
    assert isinstance(scene.sensor, SENSORS[scene.sensor.kind])
    np.testing.assert_array_equal(scene.sensor.positions_m, scene.cameras_m)
    spec = SceneSpec.model_validate(preset_scene("seed-cube-2-obstacles"))
    np.testing.assert_array_equal(scene.sensor.fov_rad, [c.fov_rad for c in spec.cameras])
    problem = TrackingProblem(scene.sensor, np.full((2, 3, scene.cameras), np.nan),
                              np.zeros((3, 2)), 0.02)
    assert problem.dimension == 2 and problem.shape == (2, 3, scene.cameras)
    assert isinstance(problem.sensor, SENSORS[problem.sensor.kind])
    np.testing.assert_array_equal(problem.sensor.noise_std,
                                  [spec.noise_std_rad] * scene.cameras)


def _paired_frame(seed: int):
    """A paired sensor, one frame's measurements of 4 markers (marker 1 unseen by pair 2),
    and a Gaussian prediction of 4-dimensional states (position, velocity)."""
    rng = np.random.default_rng(seed)
    sensor = _paired_example()
    truth = rng.uniform(-3.0, 3.0, (4, 2))
    z = sensor.project(truth) + sensor.noise_std[:, None] * rng.standard_normal((4, 3, 2))
    z[1, 2] = np.nan
    x = np.concatenate([truth + 0.05 * rng.standard_normal((4, 2)), np.zeros((4, 2))], axis=1)
    A = rng.standard_normal((4, 4, 4))
    P = 1e-3 * A @ np.swapaxes(A, -1, -2) + 1e-3 * np.eye(4)
    return sensor, z, x, P


@pytest.mark.parametrize("iterations", [1, 5])
def test_the_ekf_update_of_a_multi_component_sensor_is_that_of_its_rows(iterations):
    sensor, z, x, P = _paired_frame(6)
    got = iterated_update(x, P, z, sensor, iterations, 0.0)
    flat = iterated_update(x, P, z.reshape(4, -1), sensor.interleaved(), iterations, 0.0)
    np.testing.assert_allclose(got[0], flat[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[1], flat[1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[2], flat[2])
    assert not np.allclose(got[0], x)  # the update moved the states


def test_the_ukf_update_of_a_multi_component_sensor_is_that_of_its_rows():
    sensor, z, x, P = _paired_frame(7)
    weights = merwe_weights(4, 1e-3, 2.0, 0.0)
    got = unscented_update(x, P, z, sensor, weights)
    flat = unscented_update(x, P, z.reshape(4, -1), sensor.interleaved(), weights)
    np.testing.assert_allclose(got[0], flat[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[1], flat[1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[2], flat[2])


def test_the_fisher_information_of_a_multi_component_sensor_is_that_of_its_rows():
    sensor = _paired_example()
    truth = _points(sensor, (6, 3), seed=8)
    visible = np.random.default_rng(9).random((6, 3, 3)) < 0.7
    got = measurement_information(truth, sensor, visible)
    flat = measurement_information(truth, sensor.interleaved(), np.repeat(visible, 2, axis=-1))
    np.testing.assert_allclose(got, flat, rtol=1e-12)
    assert got.shape == (6, 3, 2, 2) and (got[visible.any(axis=-1)] != 0).any()


def test_nis_of_a_two_component_sensor_is_that_of_its_bearing_rows():
    """``engine.consistency.sensor_nis`` of the paired sensor (Z = (2,)) equals that of the
    same 2C cameras as plain bearing rows, unmeasured cameras included; and it is not zero."""
    from engine.consistency import sensor_nis

    rng = np.random.default_rng(11)
    paired = _paired_example()
    plain = paired.interleaved()
    mean = rng.normal(0.0, 1.0, (4, 2))
    root = rng.normal(0.0, 0.05, (4, 2, 2))
    cov = root @ np.swapaxes(root, -1, -2) + 1e-4 * np.eye(2)
    z = paired.project(mean + rng.normal(0.0, 0.1, mean.shape))  # (M, C, 2)
    z[0, 1] = np.nan  # camera 1 did not see marker 0
    z[2] = np.nan  # marker 2 unseen
    nis, dof = sensor_nis(mean, cov, z, paired)
    expected, expected_dof = sensor_nis(mean, cov, z.reshape(4, -1), plain)
    assert dof == expected_dof == 2 * (4 * 3 - 1 - 3)
    assert nis > 1.0
    np.testing.assert_allclose(nis, expected, rtol=1e-12)
