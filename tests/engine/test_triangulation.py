"""Pinhole triangulation against independent oracles: aniposelib's ``CameraGroup`` (its DLT
``triangulate`` over every camera, and ``triangulate_optim`` refining the points on the
reprojection error, against our DLT and Gauss-Newton), OpenCV's triangulatePoints on camera
pairs (noise-free), a scipy least-squares fit of the reprojection error through
cv2.projectPoints (noisy, many cameras), the inverse Fisher information and a Monte Carlo of
the estimator's spread (the covariance).

aniposelib (installed by ``make setup`` with ``--no-deps``: ``import aniposelib`` works) does
not pull jax in at import, but ``CameraGroup.triangulate`` (0.8) imports it inside the call:
its DLT, ``triangulate_simple``, is written in ``jax.numpy`` and mapped over the points with
``jax.vmap(jax.jit(...))``. jax is left out of the setup (600 MB), so where it is missing the
aniposelib tests put a stand-in in ``sys.modules`` for the call (``jax_stand_in``): numpy as
``jax.numpy`` (the calls aniposelib makes, expand_dims / where / reshape / linalg.svd, have
numpy's semantics), ``jit`` the identity, ``vmap`` a loop over the mapped axis. aniposelib's
own code then runs unchanged: its OpenCV undistortion, its extrinsics (``cv2.Rodrigues``) and
its homogeneous SVD DLT. ``bundle_adjust`` also moves the cameras (ours are given), so it is
not an oracle here; ``triangulate_optim`` with its temporal term off (``scale_smooth`` 0) and
a linear loss is the points-only bundle: unweighted pixel reprojection error through
``cv2.projectPoints``, ours with one noise std for every camera."""

from __future__ import annotations

import sys
import types
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from scipy.optimize import least_squares

from engine.sensors import pinhole
from engine.sensors.pinhole import PinholeCamera, look_at_rotation
from engine.sensors.pinhole_kernel import triangulate_points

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


def jax_stand_in() -> types.ModuleType:
    """The part of jax aniposelib's ``CameraGroup.triangulate`` calls (module docstring)."""
    jax = types.ModuleType("jax")

    def vmap(f: Callable[..., Any], in_axes: Any = 0) -> Callable[..., Any]:
        def mapped(*args: Any) -> np.ndarray:
            axes = in_axes if isinstance(in_axes, tuple) else (in_axes,) * len(args)
            n = next(np.shape(a)[ax] for a, ax in zip(args, axes, strict=True) if ax is not None)
            return np.stack([
                f(*[a if ax is None else np.take(a, i, axis=ax)
                    for a, ax in zip(args, axes, strict=True)])
                for i in range(n)
            ])

        return mapped

    jax.numpy = np  # type: ignore[attr-defined]
    jax.jit = lambda f: f  # type: ignore[attr-defined]
    jax.vmap = vmap  # type: ignore[attr-defined]
    jax.config = types.SimpleNamespace(update=lambda *args: None)  # type: ignore[attr-defined]
    return jax


@pytest.fixture
def anipose(monkeypatch: pytest.MonkeyPatch) -> Iterator[Any]:
    """``aniposelib.cameras``, with the jax stand-in where jax is not installed."""
    cameras = pytest.importorskip(
        "aniposelib.cameras", reason="aniposelib (installed by `make setup` without its deps)"
    )
    try:
        import jax  # noqa: F401
    except ImportError:
        stand_in = jax_stand_in()
        monkeypatch.setitem(sys.modules, "jax", stand_in)
        monkeypatch.setitem(sys.modules, "jax.numpy", np)
    with warnings.catch_warnings():  # numba's object-mode notes on aniposelib's cost function
        warnings.simplefilter("ignore")
        yield cameras


def camera_group(anipose: Any, camera: PinholeCamera) -> Any:
    """The same intrinsics, distortion and extrinsics as an aniposelib ``CameraGroup``."""
    return anipose.CameraGroup([
        anipose.Camera(matrix=intrinsic_matrix(camera, c), dist=camera.distortion[c],
                       rvec=cv2.Rodrigues(camera.rotation[c])[0].ravel(),
                       tvec=camera.translation_m[c])
        for c in range(camera.cameras)
    ])


def dlt_only(camera: PinholeCamera, measured: np.ndarray) -> np.ndarray:
    """Our triangulation's DLT stage ``(P, 3)`` of centroids ``(P, C, 2)``: the compiled
    kernel with no Gauss-Newton step."""
    points, covariance = np.empty((len(measured), 3)), np.empty((len(measured), 3, 3))
    triangulate_points(
        np.ascontiguousarray(measured), camera._table, 1.0 / camera.noise_std_px,
        pinhole.TRIANGULATION_UNDISTORT_ITERATIONS, 0, pinhole.GAUSS_NEWTON_TOLERANCE_M,
        pinhole.SINGULAR_RELATIVE, points, covariance,
    )
    return points


def variant(
    camera: PinholeCamera, *, distortion: bool = True, noise_px: float | None = None
) -> PinholeCamera:
    """The camera with its lenses' distortion removed and/or one noise std for all."""
    return PinholeCamera(
        rotation=camera.rotation, translation_m=camera.translation_m, focal_px=camera.focal_px,
        principal_point_px=camera.principal_point_px, image_size_px=camera.image_size_px,
        distortion=camera.distortion if distortion else np.zeros_like(camera.distortion),
        noise_std_px=camera.noise_std_px if noise_px is None else np.full(camera.cameras,
                                                                          noise_px),
    )


def test_dlt_is_aniposelibs_camera_group_triangulate(anipose: Any) -> None:
    """Noise-free centroids through distorted lenses: aniposelib's DLT over every camera that
    sees a point (OpenCV's undistortion, 5 iterations) and ours both give the truth. Noisy,
    undistorted centroids (the same rays for both): our DLT stage (inhomogeneous least
    squares, X~ = (x, 1)) and aniposelib's (homogeneous, the smallest singular vector) minimise
    slightly different algebraic errors; they agree to micrometres, a thousandth of the
    Gauss-Newton step that our ``triangulate`` then takes on the reprojection error."""
    rng = np.random.default_rng(30)
    camera = ring_of_cameras(rng)
    group = camera_group(anipose, camera)
    truth = points_in_the_volume(rng, 60)
    pixels = camera.project(truth)  # (M, C, 2)
    hidden = rng.random(pixels.shape[:2]) < 0.4
    hidden[:, :2] = False
    pixels[hidden] = np.nan
    theirs = group.triangulate(np.transpose(pixels, (1, 0, 2)))
    np.testing.assert_allclose(theirs, truth, atol=1e-8)
    np.testing.assert_allclose(camera.triangulate(pixels[None])[0], truth, atol=1e-9)
    # noisy, undistorted
    plain = variant(camera, distortion=False)
    group = camera_group(anipose, plain)
    measured = plain.project(truth) + rng.normal(size=pixels.shape) * plain.noise_std_px[:, None]
    measured[hidden] = np.nan
    theirs = group.triangulate(np.transpose(measured, (1, 0, 2)))
    ours_dlt = dlt_only(plain, measured)
    ours = plain.triangulate(measured[None])[0]
    refinement = np.abs(ours - ours_dlt).max()
    assert 1e-4 < refinement < 5e-3  # the Gauss-Newton step: about a millimetre
    assert np.abs(ours_dlt - theirs).max() < min(2e-5, 1e-2 * refinement)
    # fewer than two cameras: both give no point
    measured[0, 1:] = np.nan
    assert np.isnan(group.triangulate(np.transpose(measured, (1, 0, 2)))[0]).all()
    assert np.isnan(plain.triangulate(measured[None])[0, 0]).all()


def test_gauss_newton_is_aniposelibs_points_only_bundle(anipose: Any) -> None:
    """Noisy centroids through distorted lenses, one noise std for every camera: aniposelib's
    ``triangulate_optim`` (its DLT, then scipy's trust-region least squares of the pixel
    reprojection error through cv2.projectPoints; temporal term off, linear loss) and our
    Gauss-Newton reach the same point. aniposelib stops at its fixed ftol 1e-3, so they agree
    to a micrometre, against the ~1 mm both moved from the DLT."""
    rng = np.random.default_rng(31)
    camera = variant(ring_of_cameras(rng), noise_px=0.3)
    assert np.abs(camera.distortion).max() > 0.01
    group = camera_group(anipose, camera)
    truth = points_in_the_volume(rng, 40)
    measured = camera.project(truth) + rng.normal(size=(40, 8, 2)) * 0.3
    hidden = rng.random((40, 8)) < 0.4
    hidden[:, :2] = False
    measured[hidden] = np.nan
    points_2d = np.transpose(measured, (1, 0, 2))[:, :, None, :]  # (C, N frames, 1 joint, 2)
    theirs = group.triangulate_optim(points_2d, scale_smooth=0.0, reproj_loss="linear")[:, 0]
    their_dlt = group.triangulate(np.transpose(measured, (1, 0, 2)))
    ours = camera.triangulate(measured[None])[0]
    moved = np.abs(theirs - their_dlt).max()
    assert moved > 1e-4  # the refinement did something
    assert np.abs(ours - theirs).max() < min(1e-6, 1e-3 * moved)
    error_mm = 1e3 * np.linalg.norm(ours - truth, axis=-1)
    assert error_mm.max() < 5.0
