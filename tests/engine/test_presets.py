"""The reference presets reproduce the shared fixtures exactly."""

import csv
import math

import numpy as np
import pytest

from engine.body_motion import marker_truth
from engine.measurement import simulate_capture
from engine.presets import PLANAR_PRESETS
from engine.scene import build_scene
from engine.spec import SceneSpec


def _fixture(shared_dir, name, cameras):
    truth = np.full((201, 8, 2), np.nan)
    occluded = np.zeros((201, 8, cameras), dtype=bool)
    with (shared_dir / "fixtures" / f"{name}.csv").open() as handle:
        for row in csv.DictReader(handle):
            k, m = int(row["frame"]), int(row["marker"]) - 1
            truth[k, m] = float(row["x_m"]), float(row["y_m"])
            occluded[k, m] = [row[f"cam{c + 1}_occluded"] == "1" for c in range(cameras)]
    return truth, occluded


@pytest.mark.parametrize("name", sorted(PLANAR_PRESETS))
def test_preset_matches_fixture(shared_dir, name):
    scene_spec = SceneSpec.model_validate({"preset": name})
    scene = build_scene(scene_spec)
    truth, occluded = _fixture(shared_dir, name, scene.cameras)
    assert scene.truth_m is not None
    assert scene.truth_m.shape == (201, 8, 2)
    np.testing.assert_allclose(scene.truth_m, truth, rtol=0, atol=1e-9)
    capture = simulate_capture(scene, np.random.default_rng(0))
    assert np.array_equal(capture.occluded, occluded)
    # Without dropout or limited view, a camera sees exactly what is not occluded.
    assert np.array_equal(capture.visible, ~occluded)


def test_seed_cube_pinned_numbers():
    spec = SceneSpec.model_validate({"preset": "seed-cube"})
    assert len(spec.cameras) == 5 and len(spec.obstacles) == 3
    assert spec.noise_std_rad == pytest.approx(math.pi / 180)
    assert spec.cameras[0].position_m == pytest.approx((0.0, 15.0))
    truth = marker_truth(spec.body, spec.motion, spec.frames, spec.frame_period_s)
    centre = truth.mean(axis=1)  # the cube's vertices are symmetric about its centre
    t = np.arange(201) / 200
    np.testing.assert_allclose(centre[:, 0], -10 + 20 * t, atol=1e-12)
    np.testing.assert_allclose(centre[:, 1], 1.5 * np.sin(2 * np.pi * t), atol=1e-12)


@pytest.mark.parametrize(
    ("name", "broken_frames"),
    [("corridor-5-cams", 47), ("corridor-6-cams", 48), ("corridor-7-cams", 0), ("seed-cube", 0)],
)
def test_two_camera_hypothesis_per_preset(shared_dir, name, broken_frames):
    scene = build_scene(SceneSpec.model_validate({"preset": name}))
    capture = simulate_capture(scene, np.random.default_rng(0))
    broken = (capture.visible.sum(axis=-1) < 2).any(axis=1)
    assert int(broken.sum()) == broken_frames


def test_preset_overrides_keep_the_rest():
    spec = SceneSpec.model_validate({"preset": "seed-cube", "noise_std_rad": 0.01, "frames": 50})
    assert spec.noise_std_rad == 0.01 and spec.frames == 50
    assert len(spec.obstacles) == 3
