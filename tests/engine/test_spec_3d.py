"""The 3D scene spec: pinhole cameras, occluders, 3D bodies and motions, centroid recordings.
Every bad input is a pydantic error naming the field and the rule."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from engine.methods import CAPABILITIES
from engine.spec import (
    ACCEL_NOISE_3D_M_S2,
    METHOD_FIELDS,
    MOTION_MODEL_3D,
    RANDOM_WALK_SPEED_3D_M_S,
    CameraSpec,
    FilterSpec,
    PinholeCameraSpec,
    RunSpec,
    SceneSpec,
)

CAMERA = {"kind": "pinhole", "position_m": [4.5, 0, 2.6], "look_at_m": [0, 0, 0.9],
          "focal_px": 1400, "image_size_px": [2048, 1088]}
CUBE = {"kind": "cube", "edge_m": 0.5}
WALK = {"kind": "random_walk", "start_m": [0, 0, 1]}


def _scene(**fields):
    return {"cameras": [CAMERA, {**CAMERA, "position_m": [-4.5, 0, 2.6]}], "body": CUBE,
            "motion": WALK, **fields}


def _errors(scene):
    """(loc, message) of each error, the SpecError's field where the error is one."""
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": scene})
    out = []
    for e in info.value.errors():
        field = getattr((e.get("ctx") or {}).get("error"), "field", None)
        out.append((field or ".".join(map(str, e["loc"])), e["msg"]))
    return out


def _named(scene, field, words):
    errors = _errors(scene)
    assert any(loc == field and words in msg for loc, msg in errors), errors


def test_a_3d_scene_validates_and_round_trips():
    spec = RunSpec.model_validate({"scene": _scene(
        occluders=[
            {"kind": "box", "centre_m": [0, 0, 0.5], "size_m": [1, 1, 1], "yaw_rad": 0.3},
            {"kind": "polygon", "vertices_m": [[2, -1, 0], [2, 1, 0], [2, 1, 2], [2, -1, 2]]},
        ],
    )})
    scene = spec.scene
    assert scene.dimension == 3 and len(scene.pinhole_cameras) == 2
    assert isinstance(scene.cameras[0], PinholeCameraSpec)
    assert scene.cameras[0].principal_point == (1024, 544)
    assert scene.cameras[0].focal_lengths_px == (1400, 1400)
    assert scene.noise_std_px == 0.3
    dumped = spec.model_dump(mode="json")
    assert "obstacles" not in dumped["scene"] and "noise_std_rad" not in dumped["scene"]
    assert RunSpec.model_validate(dumped) == spec
    with pytest.raises(TypeError):
        _ = scene.bearing_cameras


def test_planar_specs_are_unchanged_and_default_to_bearing_cameras():
    spec = SceneSpec.model_validate({"preset": "seed-cube"})
    assert spec.dimension == 2 and all(isinstance(c, CameraSpec) for c in spec.cameras)
    assert all(c.kind == "bearing" for c in spec.cameras) and spec.bearing_cameras
    dumped = spec.model_dump(mode="json")
    assert "occluders" not in dumped and "noise_std_px" not in dumped
    assert SceneSpec.model_validate(dumped) == spec
    assert SceneSpec.model_validate(
        {"cameras": [{"kind": "bearing", "position_m": [0, 1]}], "body": {"kind": "cube"},
         "motion": {"kind": "reference"}}
    ).cameras[0].position_m == (0, 1)


@pytest.mark.parametrize(
    ("camera", "words"),
    [
        ({"look_at_m": None}, "exactly one complete camera pose"),
        ({"rotation_rodrigues": [0, 0, 0], "translation_m": [0, 0, 1]}, "not both"),
        ({"look_at_m": [4.5, 0, 2.6]}, "look_at_m must differ from position_m"),
        ({"fx_px": 1000}, "exactly one focal length"),
        ({"focal_px": None, "fx_px": 1000}, "exactly one focal length"),
    ],
)
def test_bad_pinhole_cameras_name_the_rule(camera, words):
    _named(_scene(cameras=[{**CAMERA, **camera}]), "scene.cameras.0", words)


@pytest.mark.parametrize(
    ("camera", "field", "words"),
    [
        ({"image_size_px": [0, 1088]}, "scene.cameras.0.image_size_px.0", "greater than or equal"),
        ({"image_size_px": [2048.0, 1088]}, "scene.cameras.0.image_size_px.0", "integer expected"),
        ({"k1": math.inf}, "scene.cameras.0.k1", "finite"),
        ({"p2": 1e9}, "scene.cameras.0.p2", "less than or equal"),
        ({"noise_std_px": 0}, "scene.cameras.0.noise_std_px", "greater than 0"),
        ({"focal_px": -1}, "scene.cameras.0.focal_px", "greater than 0"),
        ({"position_m": [0, 0]}, "scene.cameras.0.position_m.2", "Field required"),
        ({"kind": "fisheye"}, "scene.cameras.0", "unknown camera kind 'fisheye'"),
        ({"heading_rad": 1}, "scene.cameras.0.heading_rad", "Extra inputs"),
        ({"look_at_m": [4.5, 0, 0]}, "scene.cameras.0.up", "up must not be parallel"),
        ({"up": [0, 0, 0]}, "scene.cameras.0.up", "up must be a non-zero direction"),
        ({"up": [0, 0, 1e-300]}, "scene.cameras.0.up", "up must have length at least 1e-09"),
        ({"up": [1e-200, 0, 1e-200]}, "scene.cameras.0.up", "up must have length at least"),
        ({"position_m": [1e-300, 0, 0], "look_at_m": [0, 0, 0]}, "scene.cameras.0.look_at_m",
         "look_at_m must be at least 1e-09 m from position_m"),
        ({"principal_point_px": [3000, 10]}, "scene.cameras.0.principal_point_px",
         "inside the image"),
        ({"principal_point_px": [10, -1]}, "scene.cameras.0.principal_point_px",
         "inside the image"),
    ],
)
def test_bad_pinhole_fields_are_named(camera, field, words):
    _named(_scene(cameras=[{**CAMERA, **camera}]), field, words)


def test_opencv_extrinsics_are_a_pose():
    camera = {**CAMERA, "position_m": None, "look_at_m": None,
              "rotation_rodrigues": [0.1, 0.2, 0.3], "translation_m": [0, 0, 5],
              "focal_px": None, "fx_px": 1000, "fy_px": 1010, "principal_point_px": [1000, 500]}
    spec = SceneSpec.model_validate(_scene(cameras=[camera]))
    assert spec.cameras[0].focal_lengths_px == (1000, 1010)
    assert spec.cameras[0].principal_point == (1000, 500)
    _named(_scene(cameras=[{**camera, "up": [0, 1, 0]}]), "scene.cameras.0", "up orients")


def test_one_kind_of_camera_per_scene():
    _named(_scene(cameras=[CAMERA, {"position_m": [0, 1]}]), "scene.cameras.1.kind",
           "share one kind")


def test_occluders_only_in_3d_and_obstacles_only_in_2d():
    box = {"kind": "box", "centre_m": [0, 0, 0], "size_m": [1, 1, 1]}
    planar = {"preset": "seed-cube", "obstacles": [], "occluders": [box]}
    _named(planar, "scene.occluders", "for 3D scenes")
    _named(_scene(obstacles=[{"start_m": [0, 0], "end_m": [1, 1]}]), "scene.obstacles",
           "for planar scenes")


def test_polygons_are_coplanar_and_not_degenerate():
    square = [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]]
    assert SceneSpec.model_validate(
        _scene(occluders=[{"kind": "polygon", "vertices_m": square}])
    ).occluders[0].kind == "polygon"
    bent = [*square[:3], [0, 1e-3, 1]]
    _named(_scene(occluders=[{"kind": "polygon", "vertices_m": bent}]),
           "scene.occluders.0.polygon.vertices_m", "coplanar")
    # Within the 1e-6 relative tolerance: accepted.
    nearly = [*square[:3], [0, 1e-7, 1]]
    SceneSpec.model_validate(_scene(occluders=[{"kind": "polygon", "vertices_m": nearly}]))
    line = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    _named(_scene(occluders=[{"kind": "polygon", "vertices_m": line}]),
           "scene.occluders.0.polygon.vertices_m", "not all on one line")
    _named(_scene(occluders=[{"kind": "polygon", "vertices_m": square[:2]}]),
           "scene.occluders.0.polygon.vertices_m", "at least 3")


@pytest.mark.parametrize(
    ("fields", "field", "words"),
    [
        ({"body": {"kind": "markers", "offsets_m": [[0, 0], [1, 0]]}}, "scene.body.offsets_m.0",
         "expected 3 coordinates"),
        ({"body": {"kind": "markers", "offsets_m": [[0, 0, 0], [1, 0]]}}, "scene.body.offsets_m",
         "same length"),
        ({"body": {"kind": "markers", "offsets_m": [[0, 0, 0]], "normals": [[0, 0, 0]]}},
         "scene.body.normals.0", "non-zero"),
        ({"body": {"kind": "markers", "offsets_m": [[0, 0, 0]], "normals": []}},
         "scene.body.normals", "one normal per marker"),
        ({"body": {"kind": "markers", "offsets_m": [[0, 0, 0]], "visibility_half_angle_deg": 60}},
         "scene.body.visibility_half_angle_deg", "needs scene.body.normals"),
        ({"body": {"kind": "cube", "visibility_half_angle_deg": 181}},
         "scene.body.cube.visibility_half_angle_deg", "less than or equal to 180"),
        ({"body": {"kind": "cube", "projection_scale": 0.7}}, "scene.body.projection_scale",
         "real cube"),
        ({"motion": {"kind": "line", "start_m": [0, 0], "end_m": [1, 0, 0]}},
         "scene.motion.start_m", "expected 3 coordinates"),
        ({"motion": {"kind": "waypoints", "points_m": [[0, 0, 0], [1, 0]]}},
         "scene.motion.points_m.1", "expected 3 coordinates"),
        ({"motion": {"kind": "line", "start_m": [0, 0, 0], "end_m": [1, 0, 0],
                     "rotation_rate_rad_s": 1,
                     "orientation": {"kind": "spin", "axis": [0, 0, 1], "rate_rad_s": 1}}},
         "scene.motion.rotation_rate_rad_s", "not both"),
        ({"motion": {"kind": "line", "start_m": [0, 0, 0], "end_m": [1, 0, 0],
                     "orientation": {"kind": "spin", "axis": [0, 0, 0], "rate_rad_s": 1}}},
         "scene.motion.line.orientation.spin.axis", "non-zero"),
        ({"motion": {"kind": "circle", "radius_m": 1,
                     "orientation": {"kind": "waypoints", "times_s": [0, 1, 1],
                                     "rotvecs_rad": [[0, 0, 0]] * 3}}},
         "scene.motion.circle.orientation.waypoints", "strictly increasing"),
        ({"motion": {"kind": "circle", "radius_m": 1,
                     "orientation": {"kind": "waypoints", "times_s": [0, 1],
                                     "rotvecs_rad": [[0, 0, 0]] * 3}}},
         "scene.motion.circle.orientation.waypoints", "one rotation vector per key time"),
        ({"motion": {"kind": "figure_eight", "size_m": [3, 1], "mean_speed_m_s": 0}},
         "scene.motion.figure_eight.mean_speed_m_s", "greater than 0"),
        ({"noise_std_rad": 0.01}, "scene.noise_std_rad", "not used in a 3D"),
    ],
)
def test_3d_bodies_and_motions_name_the_field(fields, field, words):
    _named(_scene(**fields), field, words)


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"motion": {"kind": "figure_eight", "size_m": [3, 1], "mean_speed_m_s": 1}},
         "scene.motion"),
        ({"motion": {"kind": "line", "start_m": [0, 0], "end_m": [1, 0],
                     "orientation": {"kind": "spin", "axis": [0, 0, 1], "rate_rad_s": 1}}},
         "scene.motion.orientation"),
        ({"body": {"kind": "markers", "offsets_m": [[0, 0]], "normals": [[0, 0, 1]]}},
         "scene.body.normals"),
        ({"motion": {"kind": "reference", "height_m": 1.0}}, "scene.motion.height_m"),
        ({"noise_std_px": 0.5}, "scene.noise_std_px"),
    ],
)
def test_3d_only_fields_in_a_planar_scene_are_named(fields, field):
    scene = {"cameras": [{"position_m": [0, 10]}], "body": {"kind": "cube"},
             "motion": {"kind": "reference"}, **fields}
    errors = _errors(scene)
    assert any(loc == field for loc, _ in errors), errors


def test_explicit_3d_positions_segments_and_prior_points():
    positions = [[[0, 0, 1], [0.1, 0, 1], [None, None, None]]] * 5
    scene = {"cameras": [CAMERA], "motion": {"kind": "explicit", "positions_m": positions,
                                             "segments": [[1, 2, 3]],
                                             "visibility_half_angle_deg": 80}}
    spec = RunSpec.model_validate({"scene": scene,
                                   "filter": {"prior_mean_m": [[0, 0, 1]] * 3}})
    assert spec.scene.frames == 5 and spec.scene.dimension == 3
    _named({**scene, "motion": {**scene["motion"], "segments": [[1, 4]]}},
           "scene.motion.segments.0", "marker 4 > M = 3")
    _named({**scene, "motion": {**scene["motion"], "segments": [[1, 2], [2]]}},
           "scene.motion.segments.1", "in two segments")
    _named({**scene, "motion": {"kind": "explicit", "positions_m": [[[0, 0]]] * 5}},
           "scene.motion.positions_m.0.0", "expected 3 coordinates")
    _named({**scene, "motion": {"kind": "explicit", "positions_m": [[[0, 0, 0]], [[0, 0]]]}},
           "scene.motion.positions_m.1.0", "has 2 coordinates")
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": scene, "filter": {"prior_mean_m": [[0, 0]] * 3}})
    assert "filter.prior_mean_m.0" in str(info.value)
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": scene, "filter": {"prior_offset_m": [0, 0]}})
    assert "filter.prior_offset_m" in str(info.value)


def test_recorded_centroids_for_pinhole_cameras():
    two = [CAMERA, {**CAMERA, "position_m": [-4.5, 0, 2.6]}]
    centroids = [[[[100.5, 200.0], None]], [[[None, None], [5.0, 6.0]]]]
    spec = SceneSpec.model_validate({"cameras": two, "recording": {
        "centroids_px": centroids, "truth_m": [[[0, 0, 1]], [[None, None, None]]]}})
    assert spec.frames == 2 and spec.recording is not None
    assert spec.recording.measurement_name == "centroids_px"
    assert spec.recording.measurements[0][0] == [(100.5, 200.0), (None, None)]
    _named({"cameras": two, "recording": {"bearings_rad": [[[0.1, 0.2]]] * 2}},
           "scene.recording.bearings_rad", "scene.recording.centroids_px")
    _named({"cameras": two, "recording": {"centroids_px": [[[[1, 2]]], [[[1, 2]]]]}},
           "scene.recording.centroids_px.0.0", "1 centroids for 2 cameras")
    _named({"cameras": two, "recording": {"centroids_px": centroids,
                                          "truth_m": [[[0, 0]], [[0, 0]]]}},
           "scene.recording.truth_m.0.0", "(T, M, 3)")
    _named({"cameras": two, "recording": {"centroids_px": centroids,
                                          "bearings_rad": [[[0, 0]]] * 2}},
           "scene.recording", "exactly one of bearings_rad")
    _named({"cameras": [{"position_m": [0, 1]}], "recording": {"centroids_px": centroids}},
           "scene.recording.centroids_px", "scene.recording.bearings_rad")
    _named({"cameras": two, "recording": {"centroids_px": centroids},
            "occluders": [{"kind": "box", "centre_m": [0, 0, 0], "size_m": [1, 1, 1]}]},
           "scene.occluders", "not used with a recording")


def test_the_openapi_schema_lists_both_camera_kinds():
    schema = RunSpec.model_json_schema()
    cameras = schema["$defs"]["SceneSpec"]["properties"]["cameras"]["items"]
    refs = {option["$ref"].rsplit("/", 1)[-1] for option in cameras["anyOf"]}
    assert refs == {"CameraSpec", "PinholeCameraSpec"}
    pinhole = schema["$defs"]["PinholeCameraSpec"]["properties"]
    assert {"position_m", "look_at_m", "up", "rotation_rodrigues", "translation_m", "focal_px",
            "fx_px", "fy_px", "principal_point_px", "image_size_px", "k1", "k2", "p1", "p2",
            "k3", "noise_std_px", "max_range_m"} <= set(pinhole)


def test_the_3d_limits_apply_at_their_bounds():
    from engine import limits

    at = {**CAMERA, "focal_px": limits.MAX_FOCAL_PX, "noise_std_px": limits.MAX_PIXEL_NOISE_STD_PX,
          "k3": -limits.MAX_DISTORTION}
    SceneSpec.model_validate(_scene(cameras=[at]))
    _named(_scene(cameras=[{**CAMERA, "focal_px": 2 * limits.MAX_FOCAL_PX}]),
           "scene.cameras.0.focal_px", "less than or equal")
    _named(_scene(cameras=[{**CAMERA, "image_size_px": [limits.MAX_IMAGE_SIZE_PX + 1, 10]}]),
           "scene.cameras.0.image_size_px.0", "less than or equal")
    box = {"kind": "box", "centre_m": [0, 0, 0], "size_m": [1, 1, 1]}
    _named(_scene(occluders=[box] * (limits.MAX_OCCLUDERS + 1)), "scene.occluders",
           "at most")
    ring = [[float(np.cos(a)), float(np.sin(a)), 0.0]
            for a in np.linspace(0, 6, limits.MAX_POLYGON_VERTICES + 1)]
    _named(_scene(occluders=[{"kind": "polygon", "vertices_m": ring}]),
           "scene.occluders.0.polygon.vertices_m", "at most")


def test_uploaded_centroids_run_like_the_simulated_capture():
    """A 3D capture uploaded as recording.centroids_px (nulls where not seen), with its truth,
    gives the filter exactly the simulated run's estimates."""
    from engine import run
    from engine.presets import preset_scene

    simulated = run(RunSpec.model_validate(
        {"scene": {"preset": "lab-8-cams-occluded", "frames": 20}, "filter": {"method": "ekf"}}
    ))
    centroids = simulated.arrays["centroids_px"]
    assert np.isnan(centroids).any()
    rows = centroids.astype(object)
    rows[np.isnan(centroids)] = None
    scene = preset_scene("lab-8-cams-occluded")
    recording = {"centroids_px": rows.tolist(), "truth_m": simulated.arrays["truth_m"].tolist()}
    uploaded = run(RunSpec.model_validate({
        "scene": {"cameras": scene["cameras"], "recording": recording, "frame_period_s": 0.01},
        "filter": {"method": "ekf"},
    }))
    np.testing.assert_array_equal(uploaded.arrays["estimates_m"], simulated.arrays["estimates_m"])
    np.testing.assert_array_equal(uploaded.arrays["visible"], simulated.arrays["visible"])


PER_MARKER_METHODS = [m for m in METHOD_FIELDS if "motion_model" in METHOD_FIELDS[m]
                      and m != "rigid" and m != "grid"]
PARTICLE_METHODS = [m for m in PER_MARKER_METHODS if CAPABILITIES[m].kind == "particle"]
KALMAN_METHODS = [m for m in PER_MARKER_METHODS if CAPABILITIES[m].kind == "gaussian"]


@pytest.mark.parametrize("method", PARTICLE_METHODS)
def test_3d_particle_methods_default_to_a_random_walk_of_their_frame_period(method):
    # The default is the random-walk step the data choose (motion_noise 'selected');
    # motion_noise 'fixed' is the random walk of 2 m/s x the frame period.
    chosen = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                     "filter": {"method": method}})
    assert chosen.filter.motion_noise == "selected"
    spec = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                   "filter": {"method": method, "motion_noise": "fixed"}})
    assert spec.filter.motion_model == MOTION_MODEL_3D == "random_walk"
    assert spec.filter.process_noise_m == pytest.approx(RANDOM_WALK_SPEED_3D_M_S * 0.02)
    assert spec.filter.accel_noise_m_s2 == ACCEL_NOISE_3D_M_S2
    assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec
    # A planar scene keeps FilterSpec's defaults, field for field.
    planar = RunSpec.model_validate({"scene": {"preset": "seed-cube"},
                                     "filter": {"method": method}})
    assert planar.filter == FilterSpec.model_validate({"method": method})


@pytest.mark.parametrize("method", KALMAN_METHODS)
def test_3d_kalman_methods_take_the_selected_motion_noise_by_default_or_on_request(method):
    """'selected' is the 3D default of kf, ekf and ukf and opt-in for iekf
    (engine.spec.SELECTED_3D_METHODS: the decision rule in the README); with no motion field
    a 3D iekf spec is the fixed random walk."""
    default = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                      "filter": {"method": method}})
    if method == "iekf":
        assert (default.filter.motion_noise, default.filter.motion_model) == (
            "fixed", "random_walk")
    else:
        assert default.filter.motion_noise == "selected"
        assert RunSpec.model_validate(default.model_dump(mode="json")) == default
    spec = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                   "filter": {"method": method, "motion_noise": "selected"}})
    assert spec.filter.motion_noise == "selected"
    dumped = spec.model_dump(mode="json")["filter"]
    assert not set(dumped) & {"motion_model", "process_noise_m", "accel_noise_m_s2"}
    assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec
    # Any motion field the client sets means fixed, as before; so does 'fixed' itself.
    for given in ({"process_noise_m": 0.01}, {"motion_model": "random_walk"},
                  {"accel_noise_m_s2": 10.0}, {"motion_noise": "fixed"}):
        fixed = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                        "filter": {"method": method, **given}}).filter
        assert fixed.motion_noise == "fixed"
    fixed = RunSpec.model_validate({"scene": _scene(frame_period_s=0.02),
                                    "filter": {"method": method, "motion_noise": "fixed"}})
    assert fixed.filter.process_noise_m == pytest.approx(RANDOM_WALK_SPEED_3D_M_S * 0.02)
    # A planar scene keeps FilterSpec's defaults (fixed), field for field.
    planar = RunSpec.model_validate({"scene": {"preset": "seed-cube"},
                                     "filter": {"method": method}})
    assert planar.filter == FilterSpec.model_validate({"method": method})
    assert planar.filter.motion_noise == "fixed"


def test_3d_motion_fields_the_client_set_win():
    def motion(**fields):
        f = RunSpec.model_validate({"scene": _scene(frame_period_s=0.01),
                                    "filter": {"method": "ekf", **fields}}).filter
        return f.motion_model, f.process_noise_m, f.accel_noise_m_s2

    assert motion(process_noise_m=0.05) == ("random_walk", 0.05, ACCEL_NOISE_3D_M_S2)
    assert motion(accel_noise_m_s2=50.0) == ("constant_velocity", 0.02, 50.0)
    assert motion(motion_model="constant_velocity") == ("constant_velocity", 0.02, 30.0)
    assert motion(motion_model="random_walk", process_noise_m=0.1, accel_noise_m_s2=150.0) == (
        "random_walk", 0.1, 150.0)


def test_3d_defaults_leave_rigid_and_triangulate_alone():
    default = FilterSpec()
    for method in ("rigid", "triangulate"):
        f = RunSpec.model_validate({"scene": _scene(), "filter": {"method": method}}).filter
        assert (f.motion_model, f.process_noise_m, f.accel_noise_m_s2) == (
            default.motion_model, default.process_noise_m, default.accel_noise_m_s2)


def test_the_3d_default_tracks_the_occluded_lab_as_well_as_triangulate_and_spline():
    """The oracle is the industry pipeline on the same measurements: the default EKF + RTS
    stays within 1.5x of triangulate + spline on lab-8-cams-occluded, where
    constant velocity at 150 m/s^2 (the planar accel default) is far off."""
    from engine.run import run

    def worst(fields):
        result = run(RunSpec.model_validate({"scene": {"preset": "lab-8-cams-occluded"},
                                             "filter": fields}))
        errors = result.arrays.get("smoothed_errors_mm", result.arrays["errors_mm"])
        return float(np.max(np.sqrt(np.nanmean(np.asarray(errors) ** 2, axis=0))))

    reference = worst({"method": "triangulate", "gap_fill": "spline"})
    default = worst({"method": "ekf", "smoother": "rts"})
    diverging = worst({"method": "ekf", "smoother": "rts", "motion_model": "constant_velocity",
                       "accel_noise_m_s2": 150.0})
    assert default <= 1.5 * reference
    assert diverging > 3 * reference


@pytest.mark.parametrize("field, value", [("particles", 123), ("resampling", "systematic"),
                                          ("ess_threshold", 0.3), ("smoother_lag_frames", 5)])
def test_particle_fields_are_not_used_by_the_3d_rigid_filter(field, value):
    """In 3D the rigid filter is a Kalman filter on SE(3): a particle field the client sets is
    a not_used_by_method error naming it; in a planar scene (a particle filter) it is taken."""
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": _scene(), "filter": {"method": "rigid", field: value}})
    (error,) = info.value.errors()
    assert error["type"] == "not_used_by_method" and error["loc"] == ("filter", field)
    assert "3D scene" in error["msg"] and "Kalman filter" in error["msg"]
    planar = RunSpec.model_validate({"scene": {"preset": "seed-cube"},
                                     "filter": {"method": "rigid", field: value}})
    assert getattr(planar.filter, field) == value


def test_the_3d_rigid_spec_dumps_without_particle_fields_and_validates_again():
    spec = RunSpec.model_validate({"scene": _scene(), "filter": {"method": "rigid"}})
    dumped = spec.model_dump(mode="json")
    assert not {"particles", "resampling", "ess_threshold"} & set(dumped["filter"])
    assert {"rigid_noise", "accel_noise_m_s2"} <= set(dumped["filter"])
    assert RunSpec.model_validate(dumped).model_dump(mode="json") == dumped
    planar = RunSpec.model_validate({"scene": {"preset": "seed-cube"},
                                     "filter": {"method": "rigid"}}).model_dump(mode="json")
    assert {"particles", "resampling", "ess_threshold"} <= set(planar["filter"])


def test_particle_fields_are_not_used_by_triangulate_nor_the_kalman_family_in_3d():
    for method in ("triangulate", "ekf"):
        with pytest.raises(ValidationError) as info:
            RunSpec.model_validate({"scene": _scene(),
                                    "filter": {"method": method, "particles": 10}})
        assert [(e["type"], e["loc"][-1]) for e in info.value.errors()] == [
            ("not_used_by_method", "particles")]


def test_a_partly_null_explicit_point_names_the_rule():
    positions = [[[0, 0, 1], [0.1, 0, 1]]] * 5
    positions = [*positions[:2], [[0, 0, 1], [0.07, None, 1]], *positions[3:]]
    scene = {"cameras": [CAMERA], "motion": {"kind": "explicit", "positions_m": positions}}
    _named(scene, "scene.motion.positions_m.2.1",
           "a point is all null (not observed) or all numbers: got [0.07, null, 1]")
    whole = [*positions[:2], [[0, 0, 1], [None, None, None]], *positions[3:]]
    assert RunSpec.model_validate({"scene": {**scene, "motion": {
        "kind": "explicit", "positions_m": whole}}}).scene.frames == 5


def test_a_partly_null_recorded_truth_point_names_the_rule():
    two = [CAMERA, {**CAMERA, "position_m": [-4.5, 0, 2.6]}]
    centroids = [[[[100.5, 200.0], None]], [[[None, None], [5.0, 6.0]]]]
    _named({"cameras": two, "recording": {"centroids_px": centroids,
                                          "truth_m": [[[0, 0, 1]], [[None, 0.5, None]]]}},
           "scene.recording.truth_m.1.0", "a point is all null (not observed) or all numbers")


# Issue-13 audit: the API stores spec.model_dump(mode="json") and the worker validates it again.

ORIENTED_CIRCLE = {"kind": "circle", "centre_m": [0, 0, 1], "radius_m": 1,
                   "orientation": {"kind": "spin", "axis": [0, 0, 1], "rate_rad_s": 3}}


def test_a_motion_with_an_orientation_round_trips_through_its_dump():
    from engine.spec import stored_run_spec

    spec = RunSpec.model_validate({"scene": {"preset": "lab-8-cams", "frames": 20,
                                             "motion": ORIENTED_CIRCLE},
                                   "filter": {"method": "ekf"}, "seed": 1})
    dumped = spec.model_dump(mode="json")
    assert "rotation_rad" not in dumped["scene"]["motion"]
    assert "rotation_rate_rad_s" not in dumped["scene"]["motion"]
    assert dumped["scene"]["motion"]["orientation"]["rate_rad_s"] == 3
    assert RunSpec.model_validate(dumped) == spec
    assert stored_run_spec(dumped) == spec
    # Stored before the fix: the unused planar rotation fields at their defaults beside it.
    old = {**dumped, "scene": {**dumped["scene"], "motion": {
        **dumped["scene"]["motion"], "rotation_rad": 0.0, "rotation_rate_rad_s": 0.0}}}
    with pytest.raises(ValidationError, match="not both"):
        RunSpec.model_validate(old)
    assert stored_run_spec(old) == spec
    # A non-default one stored beside an orientation is still an error naming it.
    bad = {**old, "scene": {**old["scene"], "motion": {**old["scene"]["motion"],
                                                       "rotation_rate_rad_s": 1.0}}}
    with pytest.raises(ValidationError, match="rotation_rate_rad_s"):
        stored_run_spec(bad)


def test_a_motion_without_an_orientation_keeps_its_rotation_in_the_dump():
    spec = RunSpec.model_validate({"scene": _scene(motion={
        "kind": "line", "start_m": [0, 0, 1], "end_m": [1, 0, 1], "rotation_rate_rad_s": 2.0})})
    motion = spec.model_dump(mode="json")["scene"]["motion"]
    assert motion["rotation_rate_rad_s"] == 2.0 and motion["rotation_rad"] == 0.0
    assert RunSpec.model_validate(spec.model_dump(mode="json")) == spec


def test_a_scene_noise_over_a_3d_preset_sets_every_preset_camera():
    from engine.scene import scene_sensor
    from engine.spec import stored_run_spec

    spec = RunSpec.model_validate({"scene": {"preset": "lab-8-cams", "frames": 20,
                                             "noise_std_px": 1.0},
                                   "filter": {"method": "triangulate"}})
    assert all(c.noise_std_px is None for c in spec.scene.pinhole_cameras)
    np.testing.assert_array_equal(scene_sensor(spec.scene).noise_std_px, np.full(8, 1.0))
    dumped = spec.model_dump(mode="json")
    assert RunSpec.model_validate(dumped) == spec == stored_run_spec(dumped)
    # Without it the preset's cameras keep their own 0.3 px.
    plain = RunSpec.model_validate({"scene": {"preset": "lab-8-cams", "frames": 20}})
    assert all(c.noise_std_px == 0.3 for c in plain.scene.pinhole_cameras)
    np.testing.assert_array_equal(scene_sensor(plain.scene).noise_std_px, np.full(8, 0.3))


def test_a_scene_noise_no_camera_takes_is_an_error_naming_it():
    own = {**CAMERA, "noise_std_px": 0.5}
    _named(_scene(cameras=[own, {**own, "position_m": [-4.5, 0, 2.6]}], noise_std_px=1.0),
           "scene.noise_std_px", "every camera gives its own")
    # Cameras given with the preset replace its cameras: theirs is what applies.
    _named({"preset": "lab-8-cams", "cameras": [own, own], "noise_std_px": 1.0},
           "scene.noise_std_px", "every camera gives its own")
    # One camera without its own takes the scene's.
    spec = RunSpec.model_validate({"scene": _scene(cameras=[own, CAMERA], noise_std_px=1.0)})
    assert spec.scene.noise_std_px == 1.0


def test_a_stored_spec_with_an_unused_scene_noise_still_validates():
    """Stored before the preset's cameras took the scene's noise: it was unused, so it goes."""
    from engine.spec import stored_run_spec

    plain = RunSpec.model_validate({"scene": {"preset": "lab-8-cams", "frames": 20}})
    old = plain.model_dump(mode="json")
    old["scene"]["noise_std_px"] = 1.0
    with pytest.raises(ValidationError, match="every camera gives its own"):
        RunSpec.model_validate(old)
    assert stored_run_spec(old) == plain


def test_a_tiny_up_that_validates_builds_its_camera():
    """An up just above MIN_DIRECTION_LENGTH is a direction like any other: the worker's
    look-at rotation takes what validation accepts."""
    from engine.scene import scene_sensor
    from engine.spec import MIN_DIRECTION_LENGTH

    spec = RunSpec.model_validate({"scene": _scene(cameras=[
        {**CAMERA, "up": [0, 0, 2 * MIN_DIRECTION_LENGTH]}, CAMERA])})
    sensor = scene_sensor(spec.scene)
    np.testing.assert_allclose(sensor.rotation[0], sensor.rotation[1], atol=1e-12)


@pytest.mark.parametrize(
    ("centroid", "words"),
    [
        ([956.29, None], "a centroid is null (not seen) or two numbers: got [956.29, null]"),
        ([None, 3.0], "got [null, 3]"),
        ([-5000, 500], "centroid (-5000, 500) lies outside camera 1's image [0, 2048) x [0, 1088)"),
        ([2048, 500], "lies outside camera 1's image"),
        ([100, 1088], "lies outside camera 1's image"),
        ([100, -0.5], "lies outside camera 1's image"),
    ],
)
def test_a_half_null_or_outside_centroid_is_an_error_naming_it(centroid, words):
    two = _scene()["cameras"]
    centroids = [[[[100.5, 200.0], None]], [[[5.0, 6.0], centroid]]]
    _named({"cameras": two, "recording": {"centroids_px": centroids}},
           "scene.recording.centroids_px.1.0.1", words)


def test_centroids_on_the_image_edges_and_null_cameras_are_accepted():
    two = _scene()["cameras"]
    centroids = [[[[0, 0], [2047.999, 1087.999]]], [[None, [None, None]]]]
    spec = SceneSpec.model_validate({"cameras": two, "recording": {"centroids_px": centroids}})
    assert spec.recording is not None
    assert spec.recording.measurements[1][0] == [(None, None), (None, None)]


RING = [{"kind": "pinhole", "position_m": [4.5 * math.cos(a), 4.5 * math.sin(a), 2.6],
         "look_at_m": [0, 0, 0.9], "focal_px": 1400, "image_size_px": [2048, 1088]}
        for a in (0.0, 1.6, 3.2, 4.8)]
UNSEEN_SECOND = {"cameras": RING, "frame_period_s": 0.01, "motion": {
    "kind": "explicit",
    "positions_m": [[[0.1 * k, 0, 1], [None, None, None], [0, 0.1 * k, 1.2]] for k in range(10)],
}}


@pytest.mark.parametrize("method", ["bootstrap", "ekf", "rigid", "grid"])
def test_an_explicit_marker_null_in_every_frame_needs_a_prior(method):
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": UNSEEN_SECOND, "filter": {"method": method}})
    errors = info.value.errors()
    assert len(errors) == 1, errors
    error = errors[0]["ctx"]["error"]
    assert error.field == "filter.prior_mean_m"
    assert "marker(s) 2: scene.motion.positions_m has no position of it in any frame" in str(
        error)
    given = [[0, 0, 1], [0, 0, 1], [0, 0, 1.2]]
    spec = RunSpec.model_validate({"scene": UNSEEN_SECOND, "filter": {"method": method,
                                                                      "prior_mean_m": given}})
    assert spec.filter.prior_mean_m is not None


def _recording(centroids, truth=None):
    return {"cameras": RING[:2], "frame_period_s": 0.01,
            "recording": {"centroids_px": centroids, **({} if truth is None else
                                                       {"truth_m": truth})}}


def test_a_recorded_marker_never_seen_by_two_cameras_needs_a_prior():
    once = [[[[1000, 500], [1000, 500]], [[900, 400], None]],
            [[[1001, 500], [1001, 500]], [None, [900, 400]]]]
    with pytest.raises(ValidationError, match=r"filter\.prior_mean_m: no prior for marker"
                       r"\(s\) 2: no truth at frame 0"):
        RunSpec.model_validate({"scene": _recording(once), "filter": {"method": "ekf"}})
    # A truth at frame 0 is its prior; two cameras in one frame can triangulate it.
    truth = [[[0, 0, 1], [0.1, 0, 1]], [[0, 0, 1], [None, None, None]]]
    RunSpec.model_validate({"scene": _recording(once, truth), "filter": {"method": "ekf"}})
    twice = [once[0], [[[1001, 500], [1001, 500]], [[900, 400], [900, 400]]]]
    RunSpec.model_validate({"scene": _recording(twice), "filter": {"method": "ekf"}})
    # triangulate needs no prior while some marker has one; none at all: still the error.
    RunSpec.model_validate({"scene": _recording(once), "filter": {"method": "triangulate"}})
    alone = [[[[1000, 500], None], [[900, 400], None]]] * 2
    with pytest.raises(ValidationError, match=r"marker\(s\) 1, 2: no truth"):
        RunSpec.model_validate({"scene": _recording(alone), "filter": {"method": "triangulate"}})


def test_triangulate_holds_a_never_seen_marker_without_a_prior_at_the_others_mean():
    """No truth, no prior_mean_m: a marker never triangulated holds the mean of the other
    markers' estimates of its frame (truth-free), flagged degenerate, no metric."""
    from engine.run import run

    spec = RunSpec.model_validate({"scene": UNSEEN_SECOND, "filter": {"method": "triangulate"}})
    result = run(spec)
    estimates = result.arrays["estimates_m"]
    assert np.isfinite(estimates).all()
    np.testing.assert_allclose(estimates[:, 1], estimates[:, [0, 2]].mean(axis=1))
    np.testing.assert_allclose(estimates[:, 0], [[0.1 * k, 0, 1] for k in range(10)], atol=0.01)
    assert result.arrays["degenerate"][:, 1].all()
    assert not result.arrays["degenerate"][:, 0].any()
    assert result.run_summary.markers[1].frames_evaluated == 0
