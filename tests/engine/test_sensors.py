"""The measurement-model contract, for every member of ``engine.sensors.SENSORS``: the Jacobian
is the derivative of the projection, the log-likelihood is the Gaussian one written in numpy,
visibility agrees with the projection; and the filters' problem hands out a registry member."""

from collections.abc import Callable

import numpy as np
import pytest

from engine.filters.base import TrackingProblem
from engine.presets import preset_scene
from engine.scene import build_scene
from engine.sensors import SENSORS, BearingCamera, Sensor
from engine.spec import SceneSpec


def _bearing_example() -> BearingCamera:
    return BearingCamera(
        positions_m=np.array([[-5.0, -4.0], [6.0, -3.0], [0.5, 7.0]]),
        noise_std_rad=np.array([0.01, 0.02, 0.005]),
        heading_rad=np.array([0.7, 2.4, -1.6]),
        fov_rad=np.array([np.pi / 2, 2 * np.pi, np.pi / 3]),
        max_range_m=np.array([np.inf, 20.0, 9.0]),
    )


EXAMPLES: dict[str, Callable[[], Sensor]] = {"bearing": _bearing_example}
"""A sensor of each registered kind, with cameras of unequal noise and limited views."""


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


@pytest.fixture(params=sorted(EXAMPLES))
def sensor(request: pytest.FixtureRequest) -> Sensor:
    return EXAMPLES[request.param]()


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
    assert np.isnan(sensor.project(on_cameras)[cameras, 0, cameras]).all()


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
    np.testing.assert_array_equal(scene.sensor.fov_rad, scene.fov_rad)
    problem = TrackingProblem(
        np.full((2, 3, scene.cameras), np.nan), scene.cameras_m, scene.noise_std_rad,
        np.zeros((3, 2)), 0.02,
    )
    assert problem.dimension == 2
    assert isinstance(problem.sensor, SENSORS[problem.sensor.kind])
    np.testing.assert_array_equal(problem.sensor.noise_std, scene.noise_std_rad)
