"""Pinhole triangulation against independent oracles: OpenCV's triangulatePoints on camera
pairs (noise-free), a scipy least-squares fit of the reprojection error through
cv2.projectPoints (noisy, many cameras), the inverse Fisher information and a Monte Carlo of
the estimator's spread (the covariance)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from engine.sensors.pinhole import PinholeCamera, look_at_rotation

cv2 = pytest.importorskip("cv2")

TARGET_M = np.array([0.0, 0.0, 0.9])


def ring_of_cameras(rng: np.random.Generator, cameras: int = 8) -> PinholeCamera:
    """A lab: cameras at 2.6 m on a 4.5 m circle looking at (0, 0, 0.9) m, 2048 x 1088 px,
    focal about 1400 px, each with a slightly different lens (distortion, principal point)."""
    angles = np.arange(cameras) * 2 * np.pi / cameras + rng.uniform(-0.1, 0.1, cameras)
    positions = np.stack([4.5 * np.cos(angles), 4.5 * np.sin(angles), np.full(cameras, 2.6)], 1)
    rotation = look_at_rotation(positions, TARGET_M)
    return PinholeCamera(
        rotation=rotation,
        translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=rng.uniform(1350.0, 1450.0, size=(cameras, 2)),
        principal_point_px=np.array([1024.0, 544.0]) + rng.uniform(-20, 20, size=(cameras, 2)),
        image_size_px=np.tile([2048.0, 1088.0], (cameras, 1)),
        distortion=rng.normal(size=(cameras, 5)) * np.array([0.08, 0.03, 0.001, 0.001, 0.005]),
        noise_std_px=rng.uniform(0.2, 0.4, size=cameras),
    )


def points_in_the_volume(rng: np.random.Generator, *shape: int) -> np.ndarray:
    return TARGET_M + rng.uniform(-1.0, 1.0, size=(*shape, 3)) * np.array([1.5, 1.5, 0.8])


def intrinsic_matrix(camera: PinholeCamera, c: int) -> np.ndarray:
    (fx, fy), (cx, cy) = camera.focal_px[c], camera.principal_point_px[c]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def test_noise_free_pairs_equal_opencvs_triangulate_points() -> None:
    rng = np.random.default_rng(20)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 50)
    pixels = camera.project(truth)  # (M, C, 2)
    extrinsic = np.concatenate([camera.rotation, camera.translation_m[:, :, None]], axis=2)
    for first, second in [(0, 1), (0, 4), (2, 7), (3, 5)]:
        measured = np.full_like(pixels, np.nan)
        measured[:, [first, second]] = pixels[:, [first, second]]
        mine = camera.triangulate(measured[None])[0]
        rays = [
            cv2.undistortPoints(pixels[:, c, None, :], intrinsic_matrix(camera, c),
                                camera.distortion[c],
                                criteria=(cv2.TERM_CRITERIA_COUNT, 50, 0.0))[:, 0].T
            for c in (first, second)
        ]
        homogeneous = cv2.triangulatePoints(extrinsic[first], extrinsic[second], *rays)
        opencv = (homogeneous[:3] / homogeneous[3]).T
        np.testing.assert_allclose(opencv, truth, atol=1e-9)  # the oracle is exact here ...
        np.testing.assert_allclose(mine, opencv, atol=1e-9)  # ... and so is the triangulation


def reprojection_oracle(
    camera: PinholeCamera, measured: np.ndarray, start: np.ndarray
) -> np.ndarray:
    """argmin_x sum_c |z_c - projectPoints_c(x)|^2 / sigma_c^2 over the cameras that saw the
    point, by scipy's Levenberg-Marquardt through OpenCV's projection."""
    rvecs = [cv2.Rodrigues(r)[0] for r in camera.rotation]
    seen = [int(c) for c in np.flatnonzero(~np.isnan(measured).any(axis=-1))]

    def residual(x: np.ndarray) -> np.ndarray:
        out = []
        for c in seen:
            pixel, _ = cv2.projectPoints(x[None], rvecs[c], camera.translation_m[c],
                                         intrinsic_matrix(camera, c), camera.distortion[c])
            out.append((measured[c] - pixel[0, 0]) / camera.noise_std_px[c])
        return np.concatenate(out)

    fit = least_squares(residual, start, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return np.asarray(fit.x)


def test_noisy_many_cameras_match_the_reprojection_least_squares_oracle() -> None:
    rng = np.random.default_rng(21)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 40)
    measured = camera.project(truth) + rng.normal(size=(40, 8, 2)) * camera.noise_std_px[:, None]
    hidden = rng.random((40, 8)) < 0.4
    hidden[:, :2] = False  # at least two cameras everywhere
    measured[hidden] = np.nan
    mine = camera.triangulate(measured[None])[0]
    for m in range(40):
        oracle = reprojection_oracle(camera, measured[m], truth[m])
        np.testing.assert_allclose(mine[m], oracle, atol=1e-8)
    error_mm = 1e3 * np.linalg.norm(mine - truth, axis=-1)
    assert error_mm.max() < 5.0  # sub-pixel noise at 4.5 m: about a millimetre


def test_fewer_than_two_cameras_or_parallel_rays_give_nan() -> None:
    rng = np.random.default_rng(22)
    camera = ring_of_cameras(rng, cameras=3)
    truth = points_in_the_volume(rng, 3)
    measured = camera.project(truth)
    measured[0, 1:] = np.nan  # one camera
    measured[1] = np.nan  # none
    measured[2, 2] = np.nan  # two: a point
    points, covariance = camera.triangulate_with_covariance(measured[None])
    assert np.isnan(points[0, :2]).all() and np.isnan(covariance[0, :2]).all()
    np.testing.assert_allclose(points[0, 2], truth[2], atol=1e-9)
    assert np.isfinite(covariance[0, 2]).all()
    # two cameras at one centre looking the same way: the sight lines coincide
    twin = PinholeCamera(
        rotation=camera.rotation[[0, 0]], translation_m=camera.translation_m[[0, 0]],
        focal_px=camera.focal_px[[0, 0]], principal_point_px=camera.principal_point_px[[0, 0]],
        image_size_px=camera.image_size_px[[0, 0]],
    )
    assert np.isnan(twin.triangulate(twin.project(truth)[None])).all()


def test_vectorised_over_frames_and_markers() -> None:
    rng = np.random.default_rng(23)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 6, 5)  # (T, M, 3)
    measured = camera.project(truth) + rng.normal(size=(6, 5, 8, 2)) * 0.3
    measured[rng.random((6, 5, 8)) < 0.3] = np.nan
    points = camera.triangulate(measured)
    assert points.shape == (6, 5, 3)
    for t in range(6):
        np.testing.assert_array_equal(points[t], camera.triangulate(measured[t : t + 1])[0])
    counts = (~np.isnan(measured).any(axis=-1)).sum(axis=-1)
    np.testing.assert_array_equal(np.isnan(points).any(axis=-1), counts < 2)


def test_covariance_is_the_inverse_fisher_information() -> None:
    rng = np.random.default_rng(24)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 10)
    measured = camera.project(truth) + rng.normal(size=(10, 8, 2)) * 0.3
    measured[rng.random((10, 8)) < 0.5] = np.nan
    measured[:, :2] = camera.project(truth)[:, :2]
    points, covariance = camera.triangulate_with_covariance(measured[None])
    jac = camera.jacobian(points[0])  # (M, C, 2, 3), checked against finite differences
    seen = ~np.isnan(measured).any(axis=-1)
    weight = np.where(seen, 1.0 / camera.noise_std_px**2, 0.0)
    information = np.einsum("mc,mczi,mczj->mij", weight, jac, jac)
    np.testing.assert_allclose(covariance[0] @ information, np.broadcast_to(np.eye(3), (10, 3, 3)),
                               atol=1e-9)


def test_covariance_predicts_the_spread_of_the_estimates() -> None:
    """Monte Carlo: 4000 noisy measurements of one point; the whitened sample covariance of
    the triangulated points is the identity (the estimator is efficient at sub-pixel noise)."""
    rng = np.random.default_rng(25)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 1)[0]
    draws = 4000
    clean = camera.project(truth[None])[0]  # (C, 2)
    measured = clean + rng.normal(size=(draws, 1, 8, 2)) * camera.noise_std_px[:, None]
    measured[:, :, 3:] = np.nan  # three cameras: a less symmetric covariance
    points, covariance = camera.triangulate_with_covariance(measured)
    errors = points[:, 0] - truth
    predicted = covariance[0, 0]
    factor = np.linalg.cholesky(predicted)
    whitened = np.linalg.solve(factor, errors.T)
    sample = whitened @ whitened.T / draws
    np.testing.assert_allclose(sample, np.eye(3), atol=0.1)  # ~0.03 sampling error
    np.testing.assert_allclose(errors.mean(axis=0), 0.0,
                               atol=4 * np.sqrt(np.diag(predicted) / draws).max())


def test_position_fixes_are_the_generic_triangulation_fixes() -> None:
    """The sensor's own fixes (one compiled pass) equal ``PositionFixes.of_triangulation``
    (its points, then the inverse Fisher information from the numpy Jacobian)."""
    from engine.sensors.base import PositionFixes

    rng = np.random.default_rng(26)
    camera = ring_of_cameras(rng)
    truth = points_in_the_volume(rng, 20, 4)
    measured = camera.project(truth) + rng.normal(size=(20, 4, 8, 2)) * 0.3
    measured[rng.random((20, 4, 8)) < 0.6] = np.nan
    fixes = camera.position_fixes(measured)
    generic = PositionFixes.of_triangulation(camera, measured)
    counts = (~np.isnan(measured).any(axis=-1)).sum(axis=-1)
    assert (counts < 2).any() and (counts >= 2).any()
    np.testing.assert_array_equal(fixes.valid, counts >= 2)
    np.testing.assert_array_equal(fixes.valid, generic.valid)
    np.testing.assert_array_equal(fixes.degenerate, generic.degenerate)
    np.testing.assert_array_equal(fixes.points_m, generic.points_m)
    np.testing.assert_allclose(fixes.covariances_m2, generic.covariances_m2, rtol=1e-8,
                               atol=1e-18)
