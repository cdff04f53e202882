"""The 3D rigid filter (engine.filters.rigid3d): SE(3) geometry against scipy, noiseless pose
recovery, NEES consistency of the filter and its RTS smoother on a body that follows the
filter's own model (with the layout learned), a marker seen by one camera alone, the
re-initialisation of a lost filter, and the FILTERS['rigid'] dispatch."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.consistency import LOST_AFTER_FRAMES
from engine.errors import Cancelled, SpecError
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.rigid import RigidOutput, rigid
from engine.filters.rigid3d import (
    RigidBody3D,
    fit_pose_3d,
    left_jacobian,
    rigid3d_pass,
    rigid3d_smooth,
    smooth_pass,
    so3_exp,
    so3_log,
)
from engine.geometry import FloatArray
from engine.sensors.pinhole import PinholeCamera, look_at_rotation
from engine.spec import FilterSpec

DT = 0.01
BOX = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * [
    0.20, 0.15, 0.10
]


def lab(cameras: int = 8, noise_px: float = 0.3) -> PinholeCamera:
    angles = 2 * np.pi * np.arange(cameras) / cameras
    positions = np.stack(
        [4.5 * np.cos(angles), 4.5 * np.sin(angles), np.full(cameras, 2.6)], axis=-1
    )
    rotation = look_at_rotation(positions, np.broadcast_to([0.0, 0.0, 0.9], positions.shape))
    return PinholeCamera(
        rotation=rotation,
        translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=np.full((cameras, 2), 1400.0),
        principal_point_px=np.tile([1024.0, 544.0], (cameras, 1)),
        image_size_px=np.tile([2048.0, 1088.0], (cameras, 1)),
        noise_std_px=np.full(cameras, noise_px),
    )


def model_motion(
    frames: int, rng: np.random.Generator, accel: float, angular_accel: float
) -> FloatArray:
    """Marker truth ``(T, 8, 3)`` of the box under the filter's own motion model."""
    p, v = np.array([0.0, 0.0, 0.9]), np.array([1.0, 0.3, 0.0])
    rot, w = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), np.array([0.5, -1.0, 2.0])
    out = np.empty((frames, BOX.shape[0], 3))
    for k in range(frames):
        if k > 0:
            a, alpha = accel * rng.standard_normal(3), angular_accel * rng.standard_normal(3)
            p = p + DT * v + DT**2 / 2 * a
            v = v + DT * a
            rot = so3_exp(DT * w + DT**2 / 2 * alpha) @ rot
            w = w + DT * alpha
        out[k] = p + BOX @ rot.T
    return out


def capture(sensor: PinholeCamera, truth: FloatArray, rng: np.random.Generator) -> FloatArray:
    pixels = sensor.project(truth)
    pixels = pixels + sensor.noise_std[:, None] * rng.standard_normal(pixels.shape)
    return np.where(sensor.visible(truth)[..., None], pixels, np.nan)


def problem_of(sensor: PinholeCamera, measured: FloatArray, truth: FloatArray) -> TrackingProblem:
    return TrackingProblem(sensor, measured, truth[0], DT)


def spec_of(**fields: object) -> FilterSpec:
    return FilterSpec.model_validate({"method": "rigid", **fields})


def nees(error: FloatArray, covariance: FloatArray) -> FloatArray:
    """e^T P^-1 e per frame and marker."""
    return np.einsum("...i,...i->...", error, np.linalg.solve(covariance, error[..., None])[..., 0])


def test_so3_against_scipy() -> None:
    rng = np.random.default_rng(0)
    for phi in [rng.normal(size=3), 1e-9 * rng.normal(size=3), np.array([0.0, 0.0, 3.0])]:
        np.testing.assert_allclose(so3_exp(phi), Rotation.from_rotvec(phi).as_matrix(),
                                   atol=1e-12)
        np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=1e-9)
        # left Jacobian: Exp(phi + eps) = Exp(J_l(phi) eps) Exp(phi) to first order in eps
        eps = 1e-6 * rng.normal(size=3)
        lhs = so3_log(so3_exp(phi + eps) @ so3_exp(phi).T)
        np.testing.assert_allclose(lhs, left_jacobian(phi) @ eps, atol=1e-11)


def test_fit_pose_3d_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(1)
    offsets = rng.normal(size=(6, 3))
    rotation = Rotation.random(random_state=2).as_matrix()
    centre = rng.normal(size=3)
    centre_fit, rotation_fit, residual = fit_pose_3d(offsets, centre + offsets @ rotation.T)
    np.testing.assert_allclose(rotation_fit, rotation, atol=1e-12)
    np.testing.assert_allclose(centre_fit, centre, atol=1e-12)
    assert residual < 1e-12
    # noisy: the same rotation as scipy's Kabsch (align_vectors) on the centred sets
    points = centre + offsets @ rotation.T + 0.01 * rng.normal(size=offsets.shape)
    _, rotation_fit, _ = fit_pose_3d(offsets, points)
    oracle, _ = Rotation.align_vectors(points - points.mean(0), offsets - offsets.mean(0))
    np.testing.assert_allclose(rotation_fit, oracle.as_matrix(), atol=1e-10)


def test_noiseless_pose_recovery_with_the_layout_learned() -> None:
    """Exact centroids of a body at constant linear and angular velocity: the pose (in the
    learnt body frame, the world frame at frame 0) and every marker are recovered."""
    sensor = lab()
    frames = 40
    truth = model_motion(frames, np.random.default_rng(3), 0.0, 0.0)
    exact = np.where(sensor.visible(truth)[..., None], sensor.project(truth), np.nan)
    problem = problem_of(sensor, exact, truth)
    spec = spec_of(rigid_layout="learned")
    out, smoothed, _, _ = rigid3d_smooth(problem, spec, np.random.default_rng(0), FilterHooks())
    assert np.abs(out.estimates_m[5:] - truth[5:]).max() < 1e-6
    assert np.abs(smoothed - truth).max() < 1e-6
    body = RigidBody3D(problem, spec, np.arange(8))
    body.run()
    first = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()  # model_motion's R_0
    for k in (10, frames - 1):
        w = np.array([0.5, -1.0, 2.0])
        expected = so3_exp(k * DT * w)  # R_k R_0^T at constant angular velocity
        assert np.linalg.norm(so3_log(body.track.rotation[k] @ expected.T)) < 1e-6
    np.testing.assert_allclose(body.offsets(body.track.x[-1]), BOX @ first.T, atol=1e-6)


@pytest.mark.parametrize("noise", ["fixed", "adaptive"])
def test_filter_and_smoother_are_consistent_and_learn_the_layout(noise: str) -> None:
    """NEES of the marker positions averages 3 (chi-square, 3 dof) when the body follows the
    model; the learnt layout's shape converges far below the frame-0 triangulation error."""
    sensor = lab()
    accel, angular = 4.0, 8.0
    spec = spec_of(rigid_layout="learned", rigid_noise=noise, accel_noise_m_s2=accel,
                   angular_accel_noise_rad_s2=angular)
    filtered, smoothed, layout_err, first_err, shape_sq, std_sq = [], [], [], [], [], []
    for run in range(4):
        rng = np.random.default_rng(10 + run)
        truth = model_motion(120, rng, accel, angular)
        problem = problem_of(sensor, capture(sensor, truth, rng), truth)
        out, est_s, cov_s, _ = rigid3d_smooth(problem, spec, rng, FilterHooks())
        skip = slice(5, None)  # the first frames fix the velocities
        filtered.append(nees(out.estimates_m - truth, out.covariances_m2)[skip].mean())
        smoothed.append(nees(est_s - truth, cov_s)[skip].mean())
        body = RigidBody3D(problem, spec, np.arange(8))
        body.run()
        learnt = body.offsets(body.track.x[-1])
        centre, rot, shape_residual = fit_pose_3d(learnt, BOX)  # the gauge removed
        layout_err.append(shape_residual)
        shape_sq.append(np.sum((centre + learnt @ rot.T - BOX) ** 2))
        assert isinstance(out, RigidOutput) and out.rigid is not None
        rows: Any = out.rigid["layout"]
        std_sq.append(np.sum(np.array([r["std_mm"] for r in rows]) ** 2) / 1e6)
        tri = sensor.triangulate(problem.measured[:1])[0]
        first_err.append(fit_pose_3d(tri - tri.mean(0), BOX)[2])
    assert 2.5 < np.mean(filtered) < 3.6, filtered
    assert 2.5 < np.mean(smoothed) < 3.6, smoothed
    assert np.mean(layout_err) < 0.3 * np.mean(first_err), (layout_err, first_err)
    # the reported shape std says how far the learnt shape is from the true one
    assert 0.5 < np.sum(shape_sq) / np.sum(std_sq) < 2.0, (shape_sq, std_sq)


def test_a_marker_seen_by_one_camera_alone_stays_bounded() -> None:
    sensor = lab()
    rng = np.random.default_rng(5)
    truth = model_motion(100, rng, 4.0, 8.0)
    measured = capture(sensor, truth, rng)
    single = slice(30, 80)
    seen = np.flatnonzero(~np.isnan(measured[30, 0, :, 0]))
    measured[single, 0, seen[1:]] = np.nan  # marker 1: one camera alone for 50 frames
    measured[single, 1] = np.nan  # marker 2: no camera at all
    problem = problem_of(sensor, measured, truth)
    assert np.isnan(sensor.triangulate(measured[single, :2])).all()
    spec = spec_of(rigid_layout="learned", accel_noise_m_s2=4.0, angular_accel_noise_rad_s2=8.0)
    out, est_s, cov_s, _ = rigid3d_smooth(problem, spec, rng, FilterHooks())
    for est, cov in ((out.estimates_m, out.covariances_m2), (est_s, cov_s)):
        error_mm = 1000 * np.linalg.norm(est[single, :2] - truth[single, :2], axis=-1)
        assert error_mm.max() < 3.0
        assert nees(est[single, :2] - truth[single, :2], cov[single, :2]).mean() < 6.0


def test_a_lost_filter_reinitialises_from_triangulation() -> None:
    sensor = lab()
    rng = np.random.default_rng(6)
    truth = model_motion(80, rng, 4.0, 8.0)
    truth[40:] += [0.3, -0.2, 0.0]  # the body jumps: no motion model explains it
    problem = problem_of(sensor, capture(sensor, truth, rng), truth)
    spec = spec_of(rigid_layout="learned", accel_noise_m_s2=4.0, angular_accel_noise_rad_s2=8.0)
    out = FILTERS["rigid"](problem, spec, rng, FilterHooks())
    assert isinstance(out, RigidOutput) and out.consistency is not None
    assert out.consistency.inconsistent[40]
    assert out.consistency.reinitialised_frames and out.consistency.reinitialised_frames[0] >= 40
    assert out.rigid is not None and out.rigid["reinitialised_frames"]
    after = out.consistency.reinitialised_frames[0] + 5
    assert 1000 * np.abs(out.estimates_m[after:] - truth[after:]).max() < 3.0
    # the smoother stops at the restart: both sides smoothed on their own
    _, smoothed, _, _ = rigid3d_smooth(problem, spec, np.random.default_rng(6), FilterHooks())
    assert 1000 * np.abs(smoothed[5:38] - truth[5:38]).max() < 3.0
    assert 1000 * np.abs(smoothed[after:] - truth[after:]).max() < 3.0
    # the fixed-noise filter does not re-initialise but flags the frames
    fixed = FILTERS["rigid"](problem, spec.model_copy(update={"rigid_noise": "fixed"}), rng,
                             FilterHooks())
    assert isinstance(fixed, RigidOutput) and fixed.consistency is not None
    assert fixed.consistency.inconsistent[40] and not fixed.consistency.reinitialised_frames


def test_rigid_record_dispatches_on_dimension() -> None:
    sensor = lab()
    rng = np.random.default_rng(7)
    truth = model_motion(20, rng, 4.0, 8.0)
    problem = problem_of(sensor, capture(sensor, truth, rng), truth)
    out = FILTERS["rigid"](problem, spec_of(), np.random.default_rng(0), FilterHooks())
    assert isinstance(out, RigidOutput) and out.rigid is not None
    assert out.rigid["rigid_layout"] == "fixed"  # 'auto' given a prior layout
    layout = out.rigid["layout"]
    assert isinstance(layout, list) and len(layout[0]["offset_m"]) == 3
    assert out.estimates_m.shape == (20, 8, 3) and out.covariances_m2.shape == (20, 8, 3, 3)
    record = FILTERS["rigid"]
    assert record.clouds is not None
    with pytest.raises(SpecError):
        record.clouds(problem, spec_of(smoother="ffbsi"), np.random.default_rng(0))
    # planar problems still run the particle filter, draw for draw
    planar = TrackingProblem.of_bearings(
        np.zeros((3, 3, 2)), np.array([[0.0, -5.0], [5.0, 0.0]]), np.full(2, 0.01),
        np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]]), 0.1,
    )
    spec = spec_of(particles=50)
    a = record(planar, spec, np.random.default_rng(1), FilterHooks())
    b = rigid(planar, spec, np.random.default_rng(1), FilterHooks())
    np.testing.assert_array_equal(a.estimates_m, b.estimates_m)


def test_free_markers_outside_the_body_are_tracked() -> None:
    sensor = lab()
    rng = np.random.default_rng(8)
    truth = model_motion(30, rng, 4.0, 8.0)
    problem = problem_of(sensor, capture(sensor, truth, rng), truth)
    spec = spec_of(rigid_markers=[1, 2, 3, 4, 5, 6], motion_model="constant_velocity",
                   accel_noise_m_s2=4.0)
    out = FILTERS["rigid"](problem, spec, rng, FilterHooks())
    assert 1000 * np.abs(out.estimates_m[5:] - truth[5:]).max() < 5.0


def test_compiled_linearisation_matches_the_sensor() -> None:
    """The kernel's point information and gradient equal the numpy path through
    PinholeCamera.project / jacobian (distortion, a camera the point is behind, unseen)."""
    base = lab()
    sensor = PinholeCamera(
        rotation=base.rotation, translation_m=base.translation_m, focal_px=base.focal_px,
        principal_point_px=base.principal_point_px, image_size_px=base.image_size_px,
        noise_std_px=np.linspace(0.2, 0.5, 8),
        distortion=np.tile([-0.2, 0.05, 1e-3, -2e-3, 0.01], (8, 1)),
    )
    rng = np.random.default_rng(9)
    truth = model_motion(3, rng, 4.0, 8.0)
    measured = capture(sensor, truth, rng)
    measured[1, 2, 3] = np.nan
    problem = problem_of(sensor, measured, truth)
    body = RigidBody3D(problem, spec_of(), np.arange(8))
    body.active[:] = True
    world = truth[1] + 0.002 * rng.normal(size=truth[1].shape)
    world[0] = sensor.positions_m[0] - 0.1 * (world[0] - sensor.positions_m[0])  # behind cam 1
    compiled = body.point_terms(1, world)
    assert not compiled[3][0, 0] and not np.isnan(measured[1, 0, 0, 0])
    assert not compiled[3][2, 3]
    body.camera_table = None
    reference = body.point_terms(1, world)
    for got, want in zip(compiled, reference, strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-9, atol=1e-9)


def test_progress_and_stop_requests_are_per_frame() -> None:
    sensor = lab()
    rng = np.random.default_rng(11)
    truth = model_motion(30, rng, 4.0, 8.0)
    problem = problem_of(sensor, capture(sensor, truth, rng), truth)
    done: list[int] = []
    hooks = FilterHooks(progress=lambda k, total: done.append(k),
                        should_stop=lambda: len(done) >= 5)
    with pytest.raises(Cancelled):
        FILTERS["rigid"](problem, spec_of(), np.random.default_rng(0), hooks)
    assert done == [1, 2, 3, 4, 5]


def test_a_marker_first_seen_late_gets_its_offset_then() -> None:
    """Marker 1 unseen for 20 frames: added at its first triangulation (delayed
    initialisation), tracked from there; the smoother carries its offset back to frame 0."""
    sensor = lab()
    rng = np.random.default_rng(12)
    truth = model_motion(60, rng, 4.0, 8.0)
    measured = capture(sensor, truth, rng)
    measured[:20, 0] = np.nan
    problem = problem_of(sensor, measured, truth)
    spec = spec_of(rigid_layout="learned", accel_noise_m_s2=4.0, angular_accel_noise_rad_s2=8.0)
    out, smoothed, cov_s, _ = rigid3d_smooth(problem, spec, rng, FilterHooks())
    error_mm = 1000 * np.linalg.norm(out.estimates_m[:, 0] - truth[:, 0], axis=-1)
    assert error_mm[:20].min() > 50.0  # unknown offset: the body centre, with a wide std
    assert np.sqrt(np.trace(out.covariances_m2[10, 0])) > 0.5
    assert error_mm[21:].max() < 3.0
    smoothed_mm = 1000 * np.linalg.norm(smoothed[:, 0] - truth[:, 0], axis=-1)
    assert smoothed_mm.max() < 3.0
    assert nees(smoothed[:, 0] - truth[:, 0], cov_s[:, 0]).mean() < 6.0
    assert isinstance(out, RigidOutput) and out.rigid is not None
    rows: Any = out.rigid["layout"]
    assert rows[0]["samples"] == 39 and rows[1]["samples"] == 60


def test_sparse_covariance_propagation_is_f_p_ft() -> None:
    sensor = lab()
    rng = np.random.default_rng(13)
    truth = model_motion(3, rng, 4.0, 8.0)
    body = RigidBody3D(problem_of(sensor, capture(sensor, truth, rng), truth), spec_of(),
                       np.arange(8))
    a = rng.normal(size=(body.n, body.n))
    p = a @ a.T
    x = rng.normal(size=body.n)
    _, _, step, spin = body.transition(x, np.eye(3))
    f = body.transition_matrix(step, spin)
    np.testing.assert_allclose(body.propagate(p, step, spin), f @ p @ f.T, rtol=1e-12,
                               atol=1e-12)


def test_the_smoothed_layout_of_a_marker_first_seen_late_is_its_learnt_offset() -> None:
    """Markers 1 and 5 unseen for the first 25 frames (gait-lab's markers first seen after
    frame 0): ``smoother_info.layout`` is the smoothed state's at a frame where every offset is
    defined, and with static offsets the smoothed offsets are the same at every frame from the
    marker's first triangulation on and equal the last filtered ones (``smooth_pass``)."""
    sensor = lab()
    rng = np.random.default_rng(17)
    truth = model_motion(70, rng, 4.0, 8.0)
    measured = capture(sensor, truth, rng)
    measured[:25, [0, 4]] = np.nan
    problem = problem_of(sensor, measured, truth)
    spec = spec_of(rigid_layout="learned", accel_noise_m_s2=4.0, angular_accel_noise_rad_s2=8.0)
    result = rigid3d_pass(problem, spec, rng, FilterHooks())
    _, _, info = smooth_pass(result)
    assert result.output.rigid is not None
    filtered: Any = result.output.rigid["layout"]
    smoothed: Any = info["layout"]
    assert [r["marker"] for r in smoothed] == list(range(1, 9))
    for got, want in zip(smoothed, filtered, strict=True):
        np.testing.assert_allclose(got["offset_m"], want["offset_m"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(got["std_mm"], want["std_mm"], rtol=1e-6)
    # the late markers' offsets are learnt (not the 0 +- 1 m placeholder of frame 0)
    learnt = np.array([r["offset_m"] for r in smoothed])
    centre, rot, _ = fit_pose_3d(learnt, BOX)
    aligned = centre + learnt @ rot.T
    assert 1000 * np.abs(aligned - BOX).max() < 2.0
    assert max(smoothed[i]["std_mm"] for i in (0, 4)) < 2.0
    assert info["kept_filtered_frames"] == [] and info["note"] is None
    # the maths: static offsets smooth to the final filtered ones at every later frame
    xs, _, ps = result.body.smooth()
    offsets = xs[:, 12:].reshape(70, 8, 3)
    added = 25  # first triangulated at frame 25: the offset is in the state from there
    np.testing.assert_allclose(offsets[added:], np.broadcast_to(offsets[-1], offsets[added:].shape),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(ps[added:, 12:, 12:], np.broadcast_to(ps[-1, 12:, 12:],
                               ps[added:, 12:, 12:].shape), rtol=0, atol=1e-12)


def test_a_body_that_is_not_rigid_is_said_so_and_still_smoothed() -> None:
    """Markers 5-8 swing 5 cm against markers 1-4 (two segments as one body), marker 1 is
    first seen at frame 25, and at frame 80 the body jumps: the test fails in nearly every
    frame (the summary and smoother_info say the body is not rigid), the filter re-initialises
    once, ``track.restart`` is exactly the re-initialised frames, and the smoother leaves only
    the frames of the lost run before the restart filtered (not every frame since the first
    inconsistent one): smoothed differs from filtered everywhere else but the last frame. The
    smoothed layout is the learnt one, marker 1 included (not frame 0's placeholder)."""
    sensor = lab()
    rng = np.random.default_rng(14)
    frames = 120
    truth = model_motion(frames, rng, 4.0, 8.0)
    swing = 0.05 * np.sin(2 * np.pi * 2.0 * DT * np.arange(frames))
    truth[:, 4:, 0] += swing[:, None]
    truth[80:] += [0.3, -0.2, 0.0]
    measured = capture(sensor, truth, rng)
    measured[:25, 0] = np.nan
    problem = problem_of(sensor, measured, truth)
    spec = spec_of(rigid_layout="learned", accel_noise_m_s2=4.0, angular_accel_noise_rad_s2=8.0)
    result = rigid3d_pass(problem, spec, rng, FilterHooks())
    out, body = result.output, result.body
    assert isinstance(out, RigidOutput) and out.consistency is not None and out.rigid is not None
    assert out.consistency.inconsistent.sum() > 0.9 * frames
    reinit = out.consistency.reinitialised_frames
    assert reinit and reinit[0] >= 80 and out.rigid["reinitialised_frames"] == reinit
    assert np.flatnonzero(body.track.restart).tolist() == reinit
    note = out.rigid["note"]
    assert isinstance(note, str) and "rigid body" in note
    smoothed, _, info = smooth_pass(result)
    kept = info["kept_filtered_frames"]
    assert isinstance(kept, list) and 0 < len(kept) <= LOST_AFTER_FRAMES
    assert max(kept) == reinit[0] - 1
    same = np.all(smoothed == out.estimates_m, axis=(1, 2))
    assert np.flatnonzero(same).tolist() == [*kept, frames - 1]
    assert isinstance(info["note"], str) and "rigid body" in info["note"]
    assert info["layout"] == out.rigid["layout"]
    layout: Any = info["layout"]
    assert 1000 * np.linalg.norm(layout[0]["offset_m"]) > 100 and layout[0]["std_mm"] < 100
    # a rigid body on its own model: no note
    rigid_truth = model_motion(60, np.random.default_rng(3), 4.0, 8.0)
    fine = rigid3d_pass(problem_of(sensor, capture(sensor, rigid_truth, rng), rigid_truth), spec,
                        rng, FilterHooks())
    assert fine.output.rigid is not None and fine.output.rigid["note"] is None
    assert smooth_pass(fine)[2]["note"] is None
