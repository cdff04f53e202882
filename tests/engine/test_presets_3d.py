"""The 3D presets reproduce their committed fixtures (tools/make_3d_fixtures.py) exactly, and
are the scenes issue 13 describes."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.errors import SpecError
from engine.occluders import single_camera_fraction
from engine.poses3d import figure_eight_loop_length_m
from engine.presets import PLANAR_PRESETS, PRESETS, preset_scene
from engine.presets3d import (
    LAB_CLUSTER_SIZE_M,
    PRESETS_3D,
    REALDATA_ENV,
    gait_segments,
    preset_visibility,
)
from engine.sensors.pinhole import PinholeCamera
from engine.spec import RunSpec, SceneSpec
from tools.make_3d_fixtures import COPIED_NOT, summary

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "presets3d"
SUMMARY = json.loads((FIXTURES / "summary.json").read_text())


@pytest.fixture(scope="module")
def built():
    """Every 3D preset's spec, truth and visibility mask, computed once."""
    out = {}
    for name in PRESETS_3D:
        spec = SceneSpec.model_validate({"preset": name})
        out[name] = (spec, *preset_visibility(spec))
    return out


@pytest.mark.parametrize("name", sorted(PRESETS_3D))
def test_preset_reproduces_its_fixture(built, name):
    spec, truth, visible = built[name]
    assert spec.dimension == 3
    assert summary(truth, visible) == SUMMARY[name]
    if name in COPIED_NOT:
        assert not (FIXTURES / f"{name}.npz").exists()  # shared data is never copied
        return
    with np.load(FIXTURES / f"{name}.npz") as fixture:
        assert np.array_equal(truth, fixture["truth_m"])
        mask = np.unpackbits(fixture["visible"])[: visible.size].reshape(visible.shape)
        assert np.array_equal(visible, mask.astype(bool))


def test_every_preset_is_listed_with_a_description():
    assert set(PRESETS) == set(PLANAR_PRESETS) | set(PRESETS_3D)
    assert all(isinstance(text, str) and len(text) > 20 for text in PRESETS.values())
    assert {"lab-8-cams", "lab-8-cams-occluded", "seed-cube-3d", "gait-lab"} <= set(PRESETS_3D)


def test_lab_is_the_issues_lab(built):
    spec, truth, visible = built["lab-8-cams"]
    cameras = spec.pinhole_cameras
    assert len(cameras) == 8 and spec.frames == 400 and spec.frame_period_s == 0.01
    sensor = PinholeCamera.from_specs(cameras, spec.noise_std_px)
    centres = sensor.positions_m
    np.testing.assert_allclose(centres[:, 2], 2.6, atol=1e-12)
    np.testing.assert_allclose(np.hypot(centres[:, 0], centres[:, 1]), 4.5, atol=1e-12)
    # Each optical axis (camera z, the third row of R) goes through (0, 0, 0.9).
    towards = np.array([0.0, 0.0, 0.9]) - centres
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    np.testing.assert_allclose(sensor.rotation[:, 2], towards, atol=1e-12)
    assert all(c.image_size_px == (2048, 1088) and c.focal_lengths_px == (1400, 1400)
               for c in cameras)
    assert np.all(sensor.noise_std_px == 0.3)
    # A rigid cluster: the 8 corners of a 0.40 x 0.30 x 0.20 box, all pairwise distances kept.
    distances = np.linalg.norm(truth[:, :, None] - truth[:, None], axis=-1)
    np.testing.assert_allclose(distances, distances[:1].repeat(400, axis=0), atol=1e-12)
    assert distances[0].max() == pytest.approx(np.linalg.norm(LAB_CLUSTER_SIZE_M))
    # Along the figure-eight at about 1.3 m/s mean speed: a loop's length over its period.
    centre = truth.mean(axis=1)
    steps = np.linalg.norm(np.diff(centre, axis=0), axis=1) / spec.frame_period_s
    assert steps.mean() == pytest.approx(1.3, rel=0.05)
    assert spec.motion is not None and spec.motion.kind == "figure_eight"
    assert figure_eight_loop_length_m(spec.motion.size_m, spec.motion.bob_amplitude_m) > 4
    # With yaw and tilt: the body turns about z and banks.
    x_edge, y_edge = truth[:, 1] - truth[:, 0], truth[:, 3] - truth[:, 0]  # in the world
    yaw = np.unwrap(np.arctan2(x_edge[:, 1], x_edge[:, 0]))
    bank = np.arcsin(y_edge[:, 2] / np.linalg.norm(y_edge, axis=-1))
    assert np.ptp(yaw) > 1.0 and np.abs(bank).max() == pytest.approx(0.25, abs=0.01)
    # Every camera sees every marker in every frame of the clean lab.
    assert visible.all()


def test_occluded_lab_meets_the_issues_visibility_targets(built):
    spec, truth, visible = built["lab-8-cams-occluded"]
    lab, lab_truth, _ = built["lab-8-cams"]
    assert np.array_equal(truth, lab_truth)
    assert spec.cameras == lab.cameras and len(spec.occluders) == 3
    for panel in spec.occluders:
        assert panel.kind == "polygon"
        vertices = np.asarray(panel.vertices_m)
        np.testing.assert_allclose(np.ptp(vertices[:, 2]), 2.0)  # 2 m tall
        np.testing.assert_allclose(np.linalg.norm(vertices[1, :2] - vertices[0, :2]), 2.0)
    stats = single_camera_fraction(visible)
    assert stats.fraction >= 0.10
    assert stats.longest_run_frames.min() >= 20
    # The description reports the measured numbers.
    text = PRESETS["lab-8-cams-occluded"]
    assert f"{100 * stats.fraction:.1f} %" in text
    low, high = map(int, re.search(r"stretches of (\d+) to (\d+) frames", text).groups())
    assert (low, high) == (stats.longest_run_frames.min(), stats.longest_run_frames.max())


def test_seed_cube_3d_is_the_thesis_scene_in_3d(built):
    spec, truth, visible = built["seed-cube-3d"]
    planar = SceneSpec.model_validate({"preset": "seed-cube"})
    sensor = PinholeCamera.from_specs(spec.pinhole_cameras, spec.noise_std_px)
    np.testing.assert_allclose(sensor.positions_m[:, :2], [c.position_m for c in planar.cameras],
                               atol=1e-12)
    np.testing.assert_allclose(sensor.positions_m[:, 2], 3.0)
    # The thesis' obstacles, extruded from the floor to 3 m.
    for segment, panel in zip(planar.obstacles, spec.occluders, strict=True):
        vertices = np.asarray(panel.vertices_m)
        np.testing.assert_allclose(vertices[:2, :2], [segment.start_m, segment.end_m])
        assert sorted(set(vertices[:, 2])) == [0.0, 3.0]
    # The real 2.1 m cube on the thesis' path: its centre is the planar cube's (whose vertices
    # are symmetric about it), at 1.05 m, and its edges are 2.1 m long.
    centre = truth.mean(axis=1)
    t = np.arange(201) / 200
    np.testing.assert_allclose(centre[:, 0], -10 + 20 * t, atol=1e-12)
    np.testing.assert_allclose(centre[:, 1], 1.5 * np.sin(2 * np.pi * t), atol=1e-12)
    np.testing.assert_allclose(centre[:, 2], 1.05, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(truth[:, 1] - truth[:, 0], axis=-1), 2.1)
    yaw = np.arctan2(*(truth[:, 1] - truth[:, 0])[:, 1::-1].T)
    np.testing.assert_allclose(np.unwrap(yaw), np.pi / 2 * t, atol=1e-12)
    assert visible.sum(axis=-1).min() >= 2  # the thesis' 2-camera hypothesis holds


def test_gait_lab_is_the_real_trial_with_a_hiding_body(built, shared_dir):
    from engine.recordings import load_marker_csv

    spec, truth, visible = built["gait-lab"]
    recording = load_marker_csv(shared_dir / "realdata" / "Eb015pi_markers.csv")
    assert truth.shape == (450, 26, 3) and spec.frame_period_s == pytest.approx(0.02)
    missing = np.isnan(truth[..., 0])
    assert np.array_equal(missing, np.isnan(recording.positions_mm[..., 0]))
    assert missing.mean() == pytest.approx(0.0193, abs=5e-4)
    # The recording, moved horizontally only (to the lab's centre), in metres.
    shift = truth - recording.positions_mm / 1000
    np.testing.assert_allclose(shift[~missing] - shift[~missing][0], 0, atol=2e-9)
    assert shift[~missing][0][2] == pytest.approx(0, abs=1e-9)
    assert not visible[missing].any()
    assert spec.motion is not None and spec.motion.kind == "explicit"
    assert spec.motion.visibility_half_angle_deg == 75
    assert [len(g) for g in spec.motion.segments] == [3, 3, 4, 4, 4, 4, 4]
    assert gait_segments(recording.marker_names)[-1] == [23, 24, 25, 26]  # PV1..3 and pv4
    # The body hides markers: fewer cameras see them than without the half-angle.
    open_spec = SceneSpec.model_validate(
        {"preset": "gait-lab", "motion": {"visibility_half_angle_deg": None, "segments": None}}
    )
    _, seen_all_round = preset_visibility(open_spec)
    assert (visible <= seen_all_round).all() and visible.sum() < 0.6 * seen_all_round.sum()


def test_gait_lab_without_its_recording_names_the_setting(monkeypatch, tmp_path):
    monkeypatch.setenv(REALDATA_ENV, str(tmp_path))
    with pytest.raises(SpecError) as info:
        preset_scene("gait-lab")
    assert info.value.field == "scene.preset" and REALDATA_ENV in info.value.message
    assert str(tmp_path) in info.value.message


def test_3d_presets_default_radii_and_override():
    spec = RunSpec.model_validate({"scene": {"preset": "lab-8-cams"}})
    assert spec.radii_mm == [5.0, 20.0, 100.0]
    assert spec.filter.prior_offset_m == (0.0, 0.0, 0.0)
    assert RunSpec.model_validate({"scene": {"preset": "seed-cube"}}).radii_mm == [100.0]
    custom = RunSpec.model_validate({"scene": {"preset": "lab-8-cams"}, "radii_mm": [1.0]})
    assert custom.radii_mm == [1.0]
    shorter = SceneSpec.model_validate({"preset": "lab-8-cams", "frames": 50,
                                        "motion": {"tilt_rad": 0.0}})
    assert shorter.frames == 50 and shorter.motion.tilt_rad == 0.0
    assert shorter.motion.mean_speed_m_s == 1.3
    # Round trip: a dumped 3D spec validates to the same spec.
    assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec


def test_preset_orientation_is_a_proper_rotation(built):
    spec, truth, _ = built["lab-8-cams"]
    edges = np.stack([truth[:, 1] - truth[:, 0], truth[:, 3] - truth[:, 0],
                      truth[:, 4] - truth[:, 0]], axis=-1)
    rotations = edges / np.array(LAB_CLUSTER_SIZE_M)
    gram = rotations @ rotations.transpose(0, 2, 1)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-12)
    # The body's x axis follows the horizontal direction of travel (yaw_follows_path).
    centre = truth.mean(axis=1)
    velocity = np.gradient(centre, spec.frame_period_s, axis=0)
    heading = np.arctan2(velocity[:, 1], velocity[:, 0])
    body_x = rotations[:, :, 0]
    yaw = np.arctan2(body_x[:, 1], body_x[:, 0])
    error = np.angle(np.exp(1j * (yaw - heading)))[1:-1]
    assert np.abs(error).max() < 0.05
    assert Rotation.from_matrix(rotations).magnitude().max() <= math.pi


@pytest.mark.parametrize("name", sorted(PRESETS_3D))
def test_the_simulated_capture_sees_what_the_fixture_pins(built, name):
    """The engine's simulation (scene -> capture) sees exactly the fixture's mask: truth and
    visibility from two paths (engine.scene / engine.measurement against preset_visibility)."""
    from engine.measurement import simulate_capture
    from engine.scene import build_scene

    spec, truth, visible = built[name]
    scene = build_scene(spec)
    assert np.array_equal(scene.truth_m, truth, equal_nan=True)
    capture = simulate_capture(scene, np.random.default_rng(0))
    assert np.array_equal(capture.visible, visible)
    assert capture.measured.shape == (*visible.shape, 2)
    assert np.array_equal(~np.isnan(capture.measured[..., 0]), visible)


def test_the_cli_lists_every_preset_with_its_description(capsys):
    from engine.cli import main

    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(PRESETS)
    assert all(line.endswith(PRESETS[line.split()[0]]) for line in lines)
