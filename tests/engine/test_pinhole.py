"""The pinhole camera against OpenCV (projection, its derivative, undistortion, Rodrigues),
finite differences (the Jacobian) and plain numpy (the compiled likelihood)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.sensors.base import CAMERA_CLEARANCE_M
from engine.sensors.pinhole import (
    DEFAULT_NOISE_STD_PX,
    PinholeCamera,
    look_at_rotation,
    rodrigues_rotation,
)

cv2 = pytest.importorskip("cv2")

DISTORTION_SCALE = np.array([0.1, 0.05, 0.002, 0.002, 0.01])
"""Typical magnitudes of (k1, k2, p1, p2, k3) of a calibrated machine-vision lens."""


def random_cameras(
    rng: np.random.Generator, cameras: int = 5, distorted: bool = True
) -> tuple[PinholeCamera, np.ndarray]:
    """Cameras with the world origin about 5 m in front of them (t ~ (0, 0, 5): x_cam = R x + t),
    random orientations, intrinsics and distortion; and their Rodrigues vectors."""
    rvec = rng.normal(size=(cameras, 3)) * 0.8
    translation = rng.normal(size=(cameras, 3)) * 0.3 + np.array([0.0, 0.0, 5.0])
    focal = rng.uniform(800.0, 1600.0, size=(cameras, 2))
    principal = rng.uniform(400.0, 600.0, size=(cameras, 2))
    distortion = rng.normal(size=(cameras, 5)) * DISTORTION_SCALE * distorted
    camera = PinholeCamera(
        rotation=rodrigues_rotation(rvec),
        translation_m=translation,
        focal_px=focal,
        principal_point_px=principal,
        image_size_px=np.tile([1000.0, 1000.0], (cameras, 1)),
        distortion=distortion,
        noise_std_px=rng.uniform(0.2, 0.5, size=cameras),
    )
    return camera, rvec


def intrinsic_matrix(camera: PinholeCamera, c: int) -> np.ndarray:
    (fx, fy), (cx, cy) = camera.focal_px[c], camera.principal_point_px[c]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def points_near_origin(rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.normal(size=(count, 3)) * 0.8


def test_projection_is_opencvs_project_points() -> None:
    rng = np.random.default_rng(1)
    camera, rvec = random_cameras(rng)
    points = points_near_origin(rng, 200)
    pixels = camera.project(points)  # (M, C, 2)
    assert pixels.shape == (200, camera.cameras, 2)
    for c in range(camera.cameras):
        expected, _ = cv2.projectPoints(
            points, rvec[c], camera.translation_m[c], intrinsic_matrix(camera, c),
            camera.distortion[c],
        )
        np.testing.assert_allclose(pixels[:, c], expected[:, 0], rtol=0, atol=1e-9)


def test_projection_broadcasts_over_leading_axes() -> None:
    rng = np.random.default_rng(2)
    camera, _ = random_cameras(rng, cameras=3)
    points = points_near_origin(rng, 24).reshape(2, 3, 4, 3)
    pixels = camera.project(points)
    assert pixels.shape == (2, 3, 4, 3, 2)
    np.testing.assert_array_equal(pixels[1, 2], camera.project(points[1, 2]))


def test_behind_the_camera_is_nan_and_singular() -> None:
    rng = np.random.default_rng(3)
    camera, _ = random_cameras(rng, cameras=2)
    centres = camera.positions_m
    # camera 0's centre, and a point behind camera 0 (its centre minus its optical axis)
    behind = centres[0] - camera.rotation[0, 2]
    points = np.stack([centres[0], behind, np.zeros(3)])
    pixels = camera.project(points)
    singular = camera.singular(points)
    assert np.isnan(pixels[0, 0]).all() and np.isnan(pixels[1, 0]).all()
    assert singular[0, 0] and singular[1, 0] and not singular[2, 0]
    assert np.isfinite(pixels[2]).all()
    assert np.isnan(camera.jacobian(points)[1, 0]).all()
    assert not camera.visible(points)[:2, 0].any()


def test_camera_centres_map_to_the_camera_origin() -> None:
    rng = np.random.default_rng(4)
    camera, _ = random_cameras(rng)
    centres = camera.positions_m
    local = np.einsum("cij,cj->ci", camera.rotation, centres) + camera.translation_m
    np.testing.assert_allclose(local, 0.0, atol=1e-12)
    assert camera.dimension == 3 and camera.noise_std.shape == (camera.cameras,)


def test_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(5)
    camera, _ = random_cameras(rng)
    points = points_near_origin(rng, 50)
    jac = camera.jacobian(points)
    assert jac.shape == (50, camera.cameras, 2, 3)
    step = 1e-6
    numeric = np.stack(
        [(camera.project(points + step * e) - camera.project(points - step * e)) / (2 * step)
         for e in np.eye(3)],
        axis=-1,
    )
    np.testing.assert_allclose(jac, numeric, rtol=1e-6, atol=1e-5)


def test_jacobian_is_opencvs_derivative_in_the_translation() -> None:
    """x_cam = R x + t: d h / d t = d h / d x_cam, and d h / d x = (d h / d x_cam) R; so
    jacobian R^T is cv2.projectPoints' d/dtvec (columns 3:6 of its jacobian)."""
    rng = np.random.default_rng(6)
    camera, rvec = random_cameras(rng)
    points = points_near_origin(rng, 40)
    jac = camera.jacobian(points)
    for c in range(camera.cameras):
        _, opencv = cv2.projectPoints(
            points, rvec[c], camera.translation_m[c], intrinsic_matrix(camera, c),
            camera.distortion[c],
        )
        mine = (jac[:, c] @ camera.rotation[c].T).reshape(-1, 3)  # rows u0, v0, u1, ...
        np.testing.assert_allclose(mine, opencv[:, 3:6], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("iterations", [5, 40])
def test_undistort_is_opencvs_undistort_points(iterations: int) -> None:
    rng = np.random.default_rng(7)
    camera, _ = random_cameras(rng)
    pixels = camera.project(points_near_origin(rng, 100))
    normalised = camera.undistort(pixels, iterations=iterations)
    for c in range(camera.cameras):
        expected = cv2.undistortPoints(
            pixels[:, c, None, :], intrinsic_matrix(camera, c), camera.distortion[c],
            criteria=(cv2.TERM_CRITERIA_COUNT, iterations, 0.0),
        )[:, 0]
        np.testing.assert_allclose(normalised[:, c], expected, rtol=0, atol=1e-12)


def test_undistort_inverts_the_projection() -> None:
    rng = np.random.default_rng(8)
    camera, _ = random_cameras(rng)
    points = points_near_origin(rng, 100)
    local = camera.camera_coordinates(points)
    pixels = camera.project(points)
    pixels[3, 1] = np.nan
    normalised = camera.undistort(pixels)
    expected = local[..., :2] / local[..., 2:]
    expected[3, 1] = np.nan
    np.testing.assert_allclose(normalised, expected, rtol=0, atol=1e-12)


def test_look_at_rotation_looking_down() -> None:
    """A camera 5 m above the origin looking down (-z) with world +y up in the image: its x axis
    is world +x, its y axis (image down) world -y, its z axis (forward) world -z."""
    rotation = look_at_rotation((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))
    expected = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(rotation, expected, atol=1e-15)
    camera = PinholeCamera(
        rotation=rotation[None], translation_m=-(rotation @ [0.0, 0.0, 5.0])[None],
        focal_px=np.array([[1000.0, 1000.0]]), principal_point_px=np.array([[500.0, 400.0]]),
        image_size_px=np.array([[1000.0, 800.0]]),
    )
    pixels = camera.project(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))[:, 0]
    np.testing.assert_allclose(pixels, [[500.0, 400.0], [700.0, 400.0], [500.0, 200.0]])


def test_look_at_rotation_is_a_proper_rotation_aimed_at_the_target() -> None:
    rng = np.random.default_rng(9)
    positions = rng.normal(size=(20, 3)) * 4
    targets = rng.normal(size=(20, 3))
    rotation = look_at_rotation(positions, targets)  # up = +z
    np.testing.assert_allclose(rotation @ np.swapaxes(rotation, -1, -2),
                               np.broadcast_to(np.eye(3), (20, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-12)
    local = np.einsum("cij,cj->ci", rotation, targets - positions)
    np.testing.assert_allclose(local[:, :2], 0.0, atol=1e-12)  # on the optical axis
    assert (local[:, 2] > 0).all()
    assert (rotation[:, 1, 2] <= 0).all()  # image down has no upward (+z) component
    assert np.allclose(rotation[:, 0, 2], 0.0)  # image x stays horizontal


def test_look_at_rotation_rejects_up_along_the_view() -> None:
    with pytest.raises(ValueError, match="parallel"):
        look_at_rotation((0.0, 0.0, 3.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="target"):
        look_at_rotation((1.0, 2.0, 3.0), (1.0, 2.0, 3.0))


def test_rodrigues_rotation_is_opencvs() -> None:
    rng = np.random.default_rng(10)
    vectors = rng.normal(size=(30, 3)) * 1.5
    vectors[0] = 0.0
    rotations = rodrigues_rotation(vectors)
    for vector, rotation in zip(vectors, rotations, strict=True):
        expected, _ = cv2.Rodrigues(vector)
        np.testing.assert_allclose(rotation, expected, atol=1e-13)


def test_visible_is_in_front_inside_the_image_and_in_range() -> None:
    rotation = look_at_rotation((0.0, -5.0, 1.0), (0.0, 0.0, 1.0))
    camera = PinholeCamera(
        rotation=rotation[None], translation_m=-(rotation @ [0.0, -5.0, 1.0])[None],
        focal_px=np.array([[500.0, 500.0]]), principal_point_px=np.array([[320.0, 240.0]]),
        image_size_px=np.array([[640.0, 480.0]]), max_range_m=np.array([6.0]),
    )
    points = np.array([
        [0.0, 0.0, 1.0],  # centre of the image, 5 m
        [0.0, -10.0, 1.0],  # behind
        [3.3, 0.0, 1.0],  # right of the image: u = 320 + 500 * 3.3 / 5 = 650 > 640
        [3.1, 0.0, 1.0],  # inside: u = 630
        [0.0, 1.5, 1.0],  # on the axis, 6.5 m: out of range
    ])
    np.testing.assert_array_equal(camera.visible(points)[:, 0], [True, False, False, True, False])


def test_visible_excludes_points_a_strong_lens_folds_into_the_image() -> None:
    """k1 < 0: r (1 + k1 r^2) turns at r^2 = -1 / (3 k1); a point far off-axis beyond the turn
    projects near the centre again, but the camera cannot see it."""
    rotation = np.eye(3)[None]
    camera = PinholeCamera(
        rotation=rotation, translation_m=np.zeros((1, 3)), focal_px=np.array([[500.0, 500.0]]),
        principal_point_px=np.array([[500.0, 500.0]]), image_size_px=np.array([[1000.0, 1000.0]]),
        distortion=np.array([[-0.3, 0.0, 0.0, 0.0, 0.0]]),
    )
    points = np.array([[0.5, 0.0, 1.0], [1.9, 0.0, 1.0]])  # r^2 = 0.25 (fine), 3.61 (> 1.11)
    pixels = camera.project(points)[:, 0]
    assert 0 <= pixels[1, 0] < 1000  # folded back inside the image ...
    np.testing.assert_array_equal(camera.visible(points)[:, 0], [True, False])  # ... not seen


def numpy_log_likelihood(
    camera: PinholeCamera, positions: np.ndarray, measured: np.ndarray
) -> np.ndarray:
    """-1/2 sum_c |z_c - h_c(x)|^2 / sigma_c^2 over seen cameras, -inf behind a seen camera."""
    predicted = camera.project(positions)  # (N, M, C, 2)
    seen = ~np.isnan(measured).any(axis=-1)  # (M, C)
    squared = (((measured - predicted) / camera.noise_std_px[:, None]) ** 2).sum(axis=-1)
    squared = np.where(np.isnan(predicted).any(axis=-1), np.inf, squared)
    return -0.5 * np.where(seen, squared, 0.0).sum(axis=-1)


def test_log_likelihood_kernel_is_the_numpy_formula() -> None:
    rng = np.random.default_rng(11)
    camera, _ = random_cameras(rng, cameras=6)
    truth = points_near_origin(rng, 4)
    measured = camera.project(truth) + rng.normal(size=(4, 6, 2)) * camera.noise_std_px[:, None]
    measured[0, 2] = np.nan  # camera 2 did not see marker 0
    measured[1, :] = np.nan  # nobody saw marker 1
    measured[2, 4, 1] = np.nan  # half a centroid is no centroid
    positions = truth + rng.normal(size=(1100, 4, 3)) * 0.01  # 1100: blocks of 512 and a rest
    positions[7, 3] = camera.positions_m[0] - camera.rotation[0, 2]  # behind camera 0
    log_lik = camera.log_likelihood(positions, measured)
    expected = numpy_log_likelihood(camera, positions, measured)
    assert log_lik.shape == (1100, 4)
    assert log_lik[7, 3] == -np.inf and (log_lik[:, 1] == 0.0).all()
    np.testing.assert_allclose(log_lik, expected, rtol=1e-10, atol=1e-9)
    strided = np.swapaxes(np.swapaxes(positions, 0, 1).copy(), 0, 1)  # not C-contiguous
    np.testing.assert_array_equal(camera.log_likelihood(strided, measured), log_lik)


def test_residual_and_sample_mean() -> None:
    rng = np.random.default_rng(12)
    camera, _ = random_cameras(rng, cameras=3)
    samples = rng.normal(size=(4, 7, 3, 2))  # (M, S, C, 2)
    weights = rng.dirichlet(np.ones(7))
    mean = camera.sample_mean(samples, weights)
    np.testing.assert_allclose(mean, (weights[None, :, None, None] * samples).sum(axis=1))
    np.testing.assert_array_equal(camera.residual(samples[0], samples[1]), samples[0] - samples[1])


def test_defaults_and_shape_checks() -> None:
    camera = PinholeCamera(
        rotation=np.eye(3)[None].repeat(2, axis=0), translation_m=np.zeros((2, 3)),
        focal_px=np.ones((2, 2)), principal_point_px=np.zeros((2, 2)),
        image_size_px=np.ones((2, 2)),
    )
    np.testing.assert_array_equal(camera.distortion, np.zeros((2, 5)))
    np.testing.assert_array_equal(camera.noise_std_px, [DEFAULT_NOISE_STD_PX] * 2)
    assert np.isinf(camera.max_range_m).all()
    with pytest.raises(ValueError, match="focal_px"):
        PinholeCamera(rotation=np.eye(3)[None], translation_m=np.zeros((1, 3)),
                      focal_px=np.ones(2), principal_point_px=np.zeros((1, 2)),
                      image_size_px=np.ones((1, 2)))
    assert CAMERA_CLEARANCE_M > 0
    with pytest.raises(ValueError, match="centroids of shape"):
        camera.log_likelihood(np.zeros((4, 1, 3)), np.zeros((1, 3, 2)))  # 3 cameras, not 2
    with pytest.raises(ValueError, match="centroids of shape"):
        camera.triangulate(np.zeros((5, 1, 3, 2)))


def test_from_specs_reads_both_pose_forms_intrinsics_and_defaults() -> None:
    from engine.spec import PinholeCameraSpec

    rvec = np.array([0.2, -0.4, 0.1])
    specs = [
        PinholeCameraSpec(kind="pinhole", position_m=(4.0, 0.0, 2.6), look_at_m=(0.0, 0.0, 0.9),
                          focal_px=1400.0, image_size_px=(2048, 1088), k1=-0.1, p2=0.001,
                          max_range_m=8.0),
        PinholeCameraSpec(kind="pinhole", rotation_rodrigues=tuple(rvec),
                          translation_m=(0.1, -0.2, 4.0), fx_px=1000.0, fy_px=1100.0,
                          principal_point_px=(300.0, 200.0), image_size_px=(640, 480),
                          noise_std_px=0.5),
    ]
    camera = PinholeCamera.from_specs(specs, default_noise=None)
    expected_rotation = look_at_rotation((4.0, 0.0, 2.6), (0.0, 0.0, 0.9))
    np.testing.assert_allclose(camera.rotation[0], expected_rotation)
    np.testing.assert_allclose(camera.positions_m[0], [4.0, 0.0, 2.6], atol=1e-12)
    np.testing.assert_allclose(camera.rotation[1], cv2.Rodrigues(rvec)[0], atol=1e-13)
    np.testing.assert_allclose(camera.translation_m[1], [0.1, -0.2, 4.0])
    np.testing.assert_array_equal(camera.focal_px, [[1400.0, 1400.0], [1000.0, 1100.0]])
    np.testing.assert_array_equal(camera.principal_point_px, [[1024.0, 544.0], [300.0, 200.0]])
    np.testing.assert_array_equal(camera.image_size_px, [[2048, 1088], [640, 480]])
    np.testing.assert_array_equal(camera.distortion[0], [-0.1, 0.0, 0.0, 0.001, 0.0])
    np.testing.assert_array_equal(camera.noise_std_px, [DEFAULT_NOISE_STD_PX, 0.5])
    np.testing.assert_array_equal(camera.max_range_m, [8.0, np.inf])
    assert PinholeCamera.from_specs(specs, default_noise=0.2).noise_std_px[0] == 0.2
    # the look-at camera sees its target at the principal point
    np.testing.assert_allclose(camera.project(np.array([[0.0, 0.0, 0.9]]))[0, 0], [1024.0, 544.0])
