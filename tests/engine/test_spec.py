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


def _spec_error_fields(spec):
    """The fields named by the SpecErrors inside a ValidationError (the API's field paths)."""
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate(spec)
    return [
        (getattr((e.get("ctx") or {}).get("error"), "field", None), e["msg"])
        for e in info.value.errors()
    ]


def test_recorded_bearings_of_the_wrong_shape_name_the_row():
    two_cameras = [{"position_m": [0, 10]}, {"position_m": [10, 0]}]

    def scene(recording):
        return {"scene": {"cameras": two_cameras, "recording": recording}}

    ragged = [[[0.1, 0.2]], [[0.1, 0.2]], [[0.1, 0.2]], [[0.1, 0.2], [0.3, 0.4]]]
    ((field, msg),) = _spec_error_fields(scene({"bearings_rad": ragged}))
    assert field == "scene.recording.bearings_rad.3"
    assert "(T, M, C)" in msg and "frame 3 has 2 markers" in msg
    cameras = [[[0.1, 0.2]], [[0.1]]]
    ((field, msg),) = _spec_error_fields(scene({"bearings_rad": cameras}))
    assert field == "scene.recording.bearings_rad.1.0"
    assert "1 bearings for 2 cameras" in msg
    three_cameras = [[[0.1, 0.2, 0.3]], [[0.1, 0.2, 0.3]]]
    ((field, msg),) = _spec_error_fields(scene({"bearings_rad": three_cameras}))
    assert field == "scene.recording.bearings_rad.0.0"
    good = [[[0.1, 0.2]], [[0.1, 0.2]]]
    ((field, msg),) = _spec_error_fields(scene({"bearings_rad": good, "truth_m": [[[0, 0]]]}))
    assert field == "scene.recording.truth_m" and "(T, M, 2) = (2, 1, 2)" in msg
    truth = [[[0, 0]], [[0, 0], [1, 1]]]
    ((field, msg),) = _spec_error_fields(scene({"bearings_rad": good, "truth_m": truth}))
    assert field == "scene.recording.truth_m.1" and "frame 1 has 2 markers" in msg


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


# Strict integers and booleans (issue 11, item 3).


@pytest.mark.parametrize("value", ["5000", True, 1000.0, None])
def test_particles_must_be_a_json_integer(value):
    errors = _error(_merge(filter__particles=value))
    assert errors == [("filter.particles", errors[0][1])], errors
    if value is not None:
        assert errors[0][1] == f"integer expected, got {type(value).__name__}"


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({**BASE, "seed": "1"}, "seed"),
        ({**BASE, "seed": False}, "seed"),
        (_merge(scene__frames=20.0), "scene.frames"),
        ({**BASE, "cloud_particles": "10"}, "cloud_particles"),
        ({**BASE, "cloud_every_frames": 2.0}, "cloud_every_frames"),
        ({**BASE, "filter": {"method": "rigid", "rigid_markers": [1, 2.0]}},
         "filter.rigid_markers.1"),
        (_merge(filter__smoother_trajectories="3"), "filter.smoother_trajectories"),
        (_merge(filter__smoother_lag_frames=True), "filter.smoother_lag_frames"),
        ({**BASE, "filter": {"method": "iekf", "iekf_iterations": 3.0}}, "filter.iekf_iterations"),
        ({**BASE, "filter": {"method": "ekf", "gaussian_samples": "100"}},
         "filter.gaussian_samples"),
        (_merge(filter__ffbsi_tries=1.5), "filter.ffbsi_tries"),
        (
            _merge(scene__motion={"kind": "random_walk", "seed": "4"}),
            "scene.motion.random_walk.seed",
        ),
    ],
)
def test_every_integer_is_strict(spec, field):
    errors = _error(spec)
    assert any(loc == field and msg.startswith("integer expected") for loc, msg in errors), errors


def test_floats_still_accept_json_integers_and_integers_still_accept_integers():
    spec = RunSpec.model_validate(
        _merge(scene__noise_std_rad=1, filter__process_noise_m=1, filter__particles=7)
    )
    assert spec.scene.noise_std_rad == 1.0 and isinstance(spec.scene.noise_std_rad, float)
    assert spec.filter.process_noise_m == 1.0 and spec.filter.particles == 7
    dumped = RunSpec.model_validate(spec.model_dump(mode="json"))
    assert dumped == spec


def _core_schemas(schema, seen=None):
    """Every nested pydantic-core schema dict (definitions followed once)."""
    seen = set() if seen is None else seen
    if isinstance(schema, dict):
        if id(schema) in seen:
            return
        seen.add(id(schema))
        yield schema
        for value in schema.values():
            yield from _core_schemas(value, seen)
    elif isinstance(schema, list | tuple):
        for value in schema:
            yield from _core_schemas(value, seen)


def test_every_integer_and_boolean_of_every_spec_model_is_strict():
    """The class, not the examples: a new int or bool field without the strict type fails."""
    import engine.spec as spec_module

    models = [
        value
        for value in vars(spec_module).values()
        if isinstance(value, type) and issubclass(value, spec_module._Spec)
    ]
    assert spec_module.RunSpec in models and len(models) > 10
    scalar_schemas = [
        (model.__name__, schema)
        for model in models
        for schema in _core_schemas(model.__pydantic_core_schema__)
        if schema.get("type") in ("int", "bool")
    ]
    assert any(name == "FilterSpec" for name, _ in scalar_schemas)
    loose = [(name, schema) for name, schema in scalar_schemas if schema.get("strict") is not True]
    assert not loose, loose
    with pytest.raises(ValidationError, match="boolean expected, got int"):
        from pydantic import TypeAdapter

        TypeAdapter(spec_module.Boolean).validate_python(1)


# Fields that the data replaces are never silently ignored (issue 11, item 6).

CAMERAS = [{"position_m": [0.0, 15.0]}, {"position_m": [15.0, 0.0]}, {"position_m": [-15.0, 0.0]}]


def _positions(frames, markers):
    return [[[0.01 * k + m, 0.5 * m] for m in range(markers)] for k in range(frames)]


def test_frames_beside_explicit_positions_must_match():
    motion = {"kind": "explicit", "positions_m": _positions(580, 8)}
    fields = _spec_error_fields({"scene": {"cameras": CAMERAS, "motion": motion, "frames": 50}})
    ((field, msg),) = fields
    assert field == "scene.frames"
    assert "scene.motion.positions_m" in msg and "580 frames" in msg and "50" in msg
    spec = RunSpec.model_validate({"scene": {"cameras": CAMERAS, "motion": motion}})
    assert spec.scene.frames == 580  # taken from the data, and what the stored spec shows
    same = RunSpec.model_validate({"scene": {"cameras": CAMERAS, "motion": motion, "frames": 580}})
    assert same == spec
    assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec


def test_frames_beside_a_recording_must_match():
    recording = {"bearings_rad": [[[0.1, 0.2, 0.3]]] * 5}
    ((field, msg),) = _spec_error_fields(
        {"scene": {"cameras": CAMERAS, "recording": recording, "frames": 500}}
    )
    assert field == "scene.frames" and "scene.recording.bearings_rad" in msg and "5 frames" in msg
    spec = RunSpec.model_validate({"scene": {"cameras": CAMERAS, "recording": recording}})
    assert spec.scene.frames == 5
    assert RunSpec.model_validate(spec.model_dump()) == spec


def test_a_body_beside_explicit_positions_is_an_error():
    motion = {"kind": "explicit", "positions_m": _positions(10, 8)}
    body = {"kind": "markers", "offsets_m": [[0, 0], [1, 0], [0, 1]]}
    ((field, msg),) = _spec_error_fields(
        {"scene": {"cameras": CAMERAS, "motion": motion, "body": body}}
    )
    assert field == "scene.body" and "scene.motion.positions_m" in msg


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ({"body": {"kind": "cube"}}, "scene.body"),
        ({"motion": {"kind": "reference"}}, "scene.motion"),
        ({"obstacles": [{"start_m": [0, 1], "end_m": [1, 1]}]}, "scene.obstacles"),
        ({"dropout_p": 0.1}, "scene.dropout_p"),
        ({"cameras": [{**CAMERAS[0], "fov_rad": 1.0}, *CAMERAS[1:]]}, "scene.cameras.0.fov_rad"),
        (
            {"cameras": [CAMERAS[0], {**CAMERAS[1], "max_range_m": 5.0}, CAMERAS[2]]},
            "scene.cameras.1.max_range_m",
        ),
    ],
)
def test_simulation_fields_beside_a_recording_are_errors(extra, field):
    scene = {"cameras": CAMERAS, "recording": {"bearings_rad": [[[0.1, 0.2, 0.3]]] * 3}, **extra}
    ((named, msg),) = _spec_error_fields({"scene": scene})
    assert named == field and "recording" in msg


def test_presets_with_overrides_keep_working():
    short = SceneSpec.model_validate({"preset": "seed-cube", "frames": 20})
    assert short.frames == 20 and short.body is not None and len(short.obstacles) == 3
    # A preset's body, frames (and, for a recording, motion and obstacles) are defaults that
    # the data replaces, not the client's fields: no contradiction.
    explicit = SceneSpec.model_validate(
        {"preset": "seed-cube", "motion": {"kind": "explicit", "positions_m": _positions(30, 4)}}
    )
    assert explicit.frames == 30 and explicit.body is None and len(explicit.obstacles) == 3
    recorded = SceneSpec.model_validate(
        {"preset": "seed-cube", "recording": {"bearings_rad": [[[0.1] * 5] * 2] * 4}}
    )
    assert recorded.frames == 4 and recorded.body is None and recorded.motion is None
    assert recorded.obstacles == [] and len(recorded.cameras) == 5
    with pytest.raises(ValidationError, match=r"scene\.frames"):
        SceneSpec.model_validate(
            {"preset": "seed-cube", "frames": 20,
             "motion": {"kind": "explicit", "positions_m": _positions(30, 4)}}
        )


def test_ragged_explicit_positions_name_the_frame():
    motion = {"kind": "explicit", "positions_m": [[[0, 0], [1, 1]], [[0, 0], [1, 1]], [[0, 0]]]}
    ((field, msg),) = _spec_error_fields({"scene": {"cameras": CAMERAS, "motion": motion}})
    assert field == "scene.motion.positions_m.2" and "frame 2 has 1 markers" in msg


def test_a_scene_bearing_noise_no_camera_takes_is_an_error_naming_it():
    """Issue-13 audit: a scene noise level that applies to no camera is an error, never
    silently unused (planar: every camera with its own noise_std_rad)."""
    cameras = [{"position_m": [0, 5], "noise_std_rad": 0.01},
               {"position_m": [5, 0], "noise_std_rad": 0.02}]
    scene = {"cameras": cameras, "body": {"kind": "cube"}, "motion": {"kind": "reference"},
             "noise_std_rad": 0.05}
    with pytest.raises(ValidationError, match=r"scene\.noise_std_rad: not used: every camera"):
        RunSpec.model_validate({"scene": scene})
    spec = RunSpec.model_validate({"scene": {**scene, "cameras": [cameras[0], {
        "position_m": [5, 0]}]}})
    assert spec.scene.noise_std_rad == 0.05


def test_a_recorded_planar_marker_never_seen_by_two_cameras_needs_a_prior():
    """Issue-13 audit: the spec alone leaves marker 2 without a prior (no truth, one bearing
    per frame): an error naming filter.prior_mean_m at validation, not a failed job."""
    scene = {"cameras": [{"position_m": [0, 5]}, {"position_m": [5, 0]}],
             "recording": {"bearings_rad": [[[0.1, 0.2], [0.3, None]], [[0.1, 0.2], [None, 0.4]]]}}
    with pytest.raises(ValidationError, match=r"filter\.prior_mean_m: no prior for marker\(s\) 2"):
        RunSpec.model_validate({"scene": scene})
    spec = RunSpec.model_validate({"scene": scene, "filter": {"prior_mean_m": [[0, 0], [1, 1]]}})
    assert spec.filter.prior_mean_m == [(0, 0), (1, 1)]
