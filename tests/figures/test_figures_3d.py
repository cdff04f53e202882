"""Report figures of a 3D job (issues 13 and 16): every run figure draws on a 3D result, the
scene as three orthographic views plus a 3D axes view, and the camera view whose points equal
an independent pinhole projection (K [R | t] x; the preset has no distortion)."""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from engine import RunSpec, run
from engine.scene import build_scene
from figures import RUN_FIGURES, render
from figures.run_figures import camera_figure
from figures.views3d import box_edges_m, camera_view, frustum_corners_m


@pytest.fixture(scope="module")
def stored() -> tuple[Any, ...]:
    spec = RunSpec.model_validate(
        {"scene": {"preset": "lab-8-cams-occluded", "frames": 30}, "filter": {"method": "ekf"},
         "seed": 1})
    result = run(spec)
    return spec, result.arrays, result.run_summary


def _projection(spec: RunSpec, points: np.ndarray) -> np.ndarray:
    """(M, C, 2) pixels by K [R | t] x from the spec's look-at cameras (no distortion)."""
    out = np.empty((points.shape[0], len(spec.scene.cameras), 2))
    cameras: list[Any] = list(spec.scene.cameras)
    for c, camera in enumerate(cameras):
        position, target = np.array(camera.position_m), np.array(camera.look_at_m)
        forward = (target - position) / np.linalg.norm(target - position)
        right = np.cross(forward, np.array(camera.up))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])  # OpenCV camera axes: x right, y down
        width, height = camera.image_size_px
        intrinsics = np.array([[camera.focal_px, 0, width / 2], [0, camera.focal_px, height / 2],
                               [0, 0, 1]])
        homogeneous = (intrinsics @ (rotation @ (points - position).T)).T
        out[:, c] = homogeneous[:, :2] / homogeneous[:, 2:]
    return out


@pytest.mark.parametrize("name", sorted(RUN_FIGURES))
def test_every_run_figure_draws_a_3d_job(stored: tuple[Any, ...], name: str) -> None:
    figure = RUN_FIGURES[name](*stored)
    ax = figure.axes[0]
    if name == "ess":  # ekf ran no particles: no ESS, said in words instead of a made-up line
        assert not ax.lines and [t.get_text() for t in ax.texts] == [
            "no ESS: ekf ran no particles here"]
    else:
        assert ax.get_title() and (ax.lines or ax.images or ax.collections)
    png = render(figure, "png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    ink = 0.01 if name == "ess" else 0.05  # a line of words has less ink than a plot
    assert imread(io.BytesIO(png), format="png")[..., :3].std() > ink
    if name == "errors":
        assert "<svg" in render(figure, "svg").decode()


def test_scene_is_three_orthographic_views_and_a_3d_view(stored: tuple[Any, ...]) -> None:
    spec, arrays, _ = stored
    figure = RUN_FIGURES["scene"](*stored)
    assert len(figure.axes) == 4 and figure.axes[3].name == "3d"
    labels = [(ax.get_xlabel(), ax.get_ylabel()) for ax in figure.axes[:3]]
    assert labels == [("x (m)", "y (m)"), ("x (m)", "z (m)"), ("y (m)", "z (m)")]
    scene = build_scene(spec.scene)
    cameras, markers = scene.cameras, arrays["truth_m"].shape[1]
    polygons = len(spec.scene.occluders)
    # per view: the polygons' outlines, per camera a rectangle and 4 rays, truth + estimate
    assert all(len(ax.lines) == polygons + 5 * cameras + 2 * markers for ax in figure.axes)
    front = figure.axes[1]
    np.testing.assert_allclose(front.collections[0].get_offsets()[:, 1], scene.cameras_m[:, 2])
    truth_line = front.lines[polygons + 5 * cameras]
    np.testing.assert_allclose(truth_line.get_ydata(), arrays["truth_m"][:, 0, 2])


def test_chronogram_marks_the_cells_seen_by_one_camera(stored: tuple[Any, ...]) -> None:
    spec, stored_arrays, summary = stored
    arrays = dict(stored_arrays)
    visible = arrays["visible"].copy()
    visible[5:9, 2] = False  # marker 3 left to camera 4 in frames 5-8, marker 6 to none in 7
    visible[5:9, 2, 3] = True
    visible[7, 5] = False
    arrays["visible"], arrays["cameras_not_seeing"] = visible, (~visible).sum(axis=2)
    single = visible.sum(axis=2) == 1
    assert single.sum() == 4
    ax = RUN_FIGURES["chronogram"](spec, arrays, summary).axes[0]
    marks = next(c for c in ax.collections if "one camera" in str(c.get_label()))
    frames, markers = np.nonzero(single)
    np.testing.assert_array_equal(marks.get_offsets(), np.stack([frames, markers + 1], axis=1))


def test_camera_figure_refuses_a_planar_scene() -> None:
    spec = RunSpec.model_validate({"scene": {"preset": "seed-cube"}})
    with pytest.raises(ValueError, match="pinhole"):
        camera_figure(spec, {}, None, 0, 0)  # type: ignore[arg-type]


def test_trajectories_have_a_z_row(stored: tuple[Any, ...]) -> None:
    figure = RUN_FIGURES["trajectories"](*stored)
    assert [ax.get_ylabel() for ax in figure.axes] == ["x (m)", "y (m)", "z (m)"]


def test_camera_view_equals_an_independent_projection(stored: tuple[Any, ...]) -> None:
    spec, arrays, summary = stored
    scene = build_scene(spec.scene)
    expected_truth = _projection(spec, arrays["truth_m"][12])
    expected_estimate = _projection(spec, arrays["estimates_m"][12])
    greyed = 0
    for camera in range(scene.cameras):
        view = camera_view(scene, arrays, camera, 12)
        truth_circles = view["truth_px"]
        np.testing.assert_allclose(view["truth_px"], expected_truth[:, camera], atol=1e-6)
        np.testing.assert_allclose(view["estimate_px"], expected_estimate[:, camera], atol=1e-6)
        seen = view["seen"]
        assert np.array_equal(np.isfinite(view["measured_px"][:, 0]), seen)
        # measured = truth projection + 0.3 px noise
        assert np.all(np.abs(view["measured_px"][seen] - expected_truth[seen, camera]) < 3.0)
        if camera not in (0, 3, 4):  # C1 sees all, C4 and C5 are behind the panels
            continue
        figure = camera_figure(spec, arrays, summary, camera, 12)
        ax = figure.axes[0]
        assert ax.get_xlabel() == "u (px)" and ax.get_ylim()[0] > ax.get_ylim()[1]  # v down
        colours = [tuple(c.get_edgecolor()[0][:3]) for c in ax.collections
                   if len(c.get_offsets()) and c.get_facecolor().size == 0]  # truth circles
        grey = sum(np.allclose(rgb, 0.62) or np.allclose(rgb, 0.82) for rgb in colours)
        assert len(colours) == int(np.isfinite(truth_circles[:, 0]).sum())
        assert grey == int((~arrays["visible"][12, :, camera]).sum())
        greyed += grey
    assert greyed > 0  # the panels hide some marker from some camera


def test_camera_figure_rejects_out_of_range(stored: tuple[Any, ...]) -> None:
    with pytest.raises(ValueError, match=r"camera must be in 0\.\.7"):
        camera_figure(*stored, 8, 0)
    with pytest.raises(ValueError, match=r"frame must be in 0\.\.29"):
        camera_figure(*stored, 0, 30)


def test_frusta_and_box_edges() -> None:
    spec = RunSpec.model_validate({"scene": {
        "preset": "lab-8-cams", "frames": 5,
        "occluders": [{"kind": "box", "centre_m": [1.0, 2.0, 0.5], "size_m": [2.0, 1.0, 1.0],
                       "yaw_rad": np.pi / 2}]}})
    scene = build_scene(spec.scene)
    corners = frustum_corners_m(scene, depth_m=2.0)
    sensor: Any = scene.sensor
    depth = np.einsum("cij,ckj->cki", sensor.rotation, corners)[..., 2] + \
        sensor.translation_m[:, None, 2]
    np.testing.assert_allclose(depth, 2.0, atol=1e-12)  # the rectangle lies at depth 2 m
    pixels = sensor.project(corners.reshape(-1, 3))  # (C*4, C, 2): each camera its own corners
    own = pixels.reshape(scene.cameras, 4, scene.cameras, 2)[np.arange(8), :, np.arange(8)]
    np.testing.assert_allclose(own, np.array([[0, 0], [2048, 0], [2048, 1088], [0, 1088]])
                               [None].repeat(8, 0), atol=1e-6)
    edges = box_edges_m(scene)
    assert edges.shape == (12, 2, 3)
    lengths = np.sort(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1))
    np.testing.assert_allclose(lengths, [1.0] * 8 + [2.0] * 4, atol=1e-12)
    corners_box = np.unique(edges.reshape(-1, 3).round(9), axis=0)
    np.testing.assert_allclose(np.ptp(corners_box[:, 0]), 1.0)  # yawed 90 deg: x extent 1 m
    np.testing.assert_allclose(np.ptp(corners_box[:, 1]), 2.0)
