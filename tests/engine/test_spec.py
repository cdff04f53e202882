"""Invalid specs fail with the field's path and the rule broken."""

import math

import pytest
from pydantic import ValidationError

from engine.spec import RunSpec, SceneSpec

BASE = {"scene": {"preset": "seed-cube"}, "filter": {"particles": 100}}


def _error(spec):
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate(spec)
    return [(".".join(map(str, e["loc"])), e["msg"]) for e in info.value.errors()]


def _merge(**scene_or_filter):
    spec = {"scene": dict(BASE["scene"]), "filter": dict(BASE["filter"])}
    for key, value in scene_or_filter.items():
        part, field = key.split("__")
        spec[part][field] = value
    return spec


@pytest.mark.parametrize(
    ("spec", "field", "words"),
    [
        (_merge(scene__cameras=[]), "scene.cameras", "at least 1"),
        (_merge(scene__noise_std_rad=0), "scene.noise_std_rad", "greater than 0"),
        (_merge(scene__noise_std_rad=-0.1), "scene.noise_std_rad", "greater than 0"),
        (_merge(scene__noise_std_rad=math.inf), "scene.noise_std_rad", "finite"),
        (_merge(scene__noise_std_rad=math.nan), "scene.noise_std_rad", "finite"),
        (_merge(scene__frames=0), "scene.frames", "greater than or equal to 2"),
        (_merge(filter__particles=0), "filter.particles", "greater than 0"),
        (_merge(filter__process_noise_m=0), "filter.process_noise_m", "greater than 0"),
        (_merge(filter__method="magic"), "filter.method", "unknown method 'magic'"),
        (_merge(filter__resampling="best"), "filter.resampling", "unknown resampling"),
        (
            _merge(scene__obstacles=[{"start_m": [1, 1], "end_m": [1, 1]}]),
            "scene.obstacles.0",
            "non-zero length",
        ),
        (
            _merge(scene__cameras=[{"position_m": [math.inf, 0]}]),
            "scene.cameras.0.position_m.0",
            "finite",
        ),
        (_merge(scene__dropout_p=1.0), "scene.dropout_p", "less than 1"),
        ({**BASE, "scene": {"preset": "no-such-cube"}}, "scene", "unknown preset 'no-such-cube'"),
        ({**BASE, "radii_mm": [0]}, "radii_mm.0", "greater than 0"),
        ({**BASE, "seed": -1}, "seed", "greater than or equal to 0"),
        ({**BASE, "particles": 5}, "particles", "Extra inputs are not permitted"),
    ],
)
def test_invalid_field_is_named(spec, field, words):
    errors = _error(spec)
    assert any(loc == field and words in msg for loc, msg in errors), errors


def test_uploaded_truth_of_the_wrong_shape():
    motion = {"kind": "explicit", "positions_m": [[[0, 0], [1, 1]], [[0, 0]]]}
    errors = _error({"scene": {"cameras": [{"position_m": [0, 10]}], "motion": motion}})
    assert any(
        loc == "scene.motion.explicit.positions_m" and "frame 1 has 1 markers" in msg
        for loc, msg in errors
    ), errors
    errors = _error(
        {
            "scene": {
                "cameras": [{"position_m": [0, 10]}],
                "motion": {"kind": "explicit", "positions_m": [[[0, 0, 0]]]},
            }
        }
    )
    assert errors and errors[0][0].startswith("scene.motion.explicit.positions_m")


def test_recorded_bearings_of_the_wrong_shape():
    two_cameras = [{"position_m": [0, 10]}, {"position_m": [10, 0]}]
    errors = _error(
        {"scene": {"cameras": two_cameras, "recording": {"bearings_rad": [[[0.1, 0.2]], [[0.1]]]}}}
    )
    assert any("(T, M, C)" in msg and "frame 1" in msg for _, msg in errors), errors
    errors = _error(
        {
            "scene": {
                "cameras": two_cameras,
                "recording": {"bearings_rad": [[[0.1, 0.2]]], "truth_m": [[[0, 0]], [[0, 0]]]},
            }
        }
    )
    assert any("recording.truth_m" in msg for _, msg in errors), errors


def test_scene_needs_motion_or_recording():
    errors = _error({"scene": {"cameras": [{"position_m": [0, 10]}]}})
    assert any("needs a motion" in msg for _, msg in errors)
    errors = _error(
        {
            "scene": {
                "cameras": [{"position_m": [0, 10]}],
                "motion": {"kind": "line", "start_m": [0, 0], "end_m": [1, 0]},
            }
        }
    )
    assert any("needs a body" in msg for _, msg in errors)


@pytest.mark.parametrize(
    "motion",
    [
        {"kind": "line", "start_m": [-5, 0], "end_m": [5, 1], "rotation_rate_rad_s": 1.0},
        {"kind": "circle", "radius_m": 4.0, "revolutions": 0.5},
        {"kind": "waypoints", "points_m": [[-5, 0], [0, 3], [5, 0]]},
    ],
)
def test_motion_generators(motion):
    from engine.scene import build_scene

    spec = SceneSpec.model_validate({"preset": "seed-cube", "motion": motion, "frames": 50})
    truth = build_scene(spec).truth_m
    assert truth is not None and truth.shape == (50, 8, 2)
    assert truth.std(axis=0).min() > 0.1  # it moves
    if motion["kind"] == "circle":
        centre = truth.mean(axis=1)
        assert abs(float(abs(centre[0] @ centre[0]) ** 0.5) - 4.0) < 1e-9
    if motion["kind"] == "waypoints":
        assert abs(truth.mean(axis=1)[-1] - [5, 0]).max() < 1e-9


def test_markers_body():
    spec = SceneSpec.model_validate(
        {
            "preset": "seed-cube",
            "body": {"kind": "markers", "offsets_m": [[0, 0], [0.5, 0], [0, 0.5]]},
        }
    )
    from engine.scene import build_scene

    truth = build_scene(spec).truth_m
    assert truth is not None and truth.shape == (201, 3, 2)
