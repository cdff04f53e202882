"""Bounded magnitudes and list sizes (issue 11, items 4 and 5), the real work budget, and the
guard that keeps a run with truth from "succeeding" with non-finite metrics."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from engine import RunSpec, SpecError, limits, run
from engine.errors import NonFiniteResult
from engine.run import (
    FINITE_METRICS,
    check_budget,
    check_runnable,
    require_finite,
    require_finite_metrics,
    work_units,
)
from engine.scene import build_scene
from engine.spec import CubeBody, RandomWalkMotion, SceneSpec, method_fields
from engine.summary import RunSummary

BASE = {"scene": {"preset": "seed-cube", "frames": 20}, "filter": {"particles": 50}}
HUGE = 1e300


def _with(path, value, base=BASE):
    spec = {"scene": dict(base["scene"]), "filter": dict(base["filter"])}
    *parents, leaf = path.split(".")
    node = spec
    for key in parents:
        node = node.setdefault(key, {})
    node[leaf] = value
    return spec


def _locs(spec):
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate(spec)
    return [(".".join(map(str, e["loc"])), e["type"]) for e in info.value.errors()]


EXPLICIT_HUGE = {"kind": "explicit", "positions_m": [[[HUGE, 0.0]]] + [[[0.0, 0.0]]] * 19}


@pytest.mark.parametrize(
    ("path", "value", "loc"),
    [
        ("filter.process_noise_m", HUGE, "filter.process_noise_m"),
        ("filter.prior_std_m", HUGE, "filter.prior_std_m"),
        ("filter.accel_noise_m_s2", HUGE, "filter.accel_noise_m_s2"),
        ("filter.prior_velocity_std_m_s", HUGE, "filter.prior_velocity_std_m_s"),
        ("filter.angular_accel_noise_rad_s2", HUGE, "filter.angular_accel_noise_rad_s2"),
        ("filter.layout_jitter_m", HUGE, "filter.layout_jitter_m"),
        ("filter.bandwidth_scale", HUGE, "filter.bandwidth_scale"),
        ("filter.ukf_beta", HUGE, "filter.ukf_beta"),
        ("filter.prior_offset_m", [HUGE, 0.0], "filter.prior_offset_m.0"),
        ("scene.frame_period_s", HUGE, "scene.frame_period_s"),
        ("scene.frame_period_s", 1e-300, "scene.frame_period_s"),
        ("scene.noise_std_rad", HUGE, "scene.noise_std_rad"),
        ("scene.body", {"kind": "cube", "edge_m": HUGE}, "scene.body.cube.edge_m"),
        ("scene.body", {"kind": "cube", "projection_scale": HUGE},
         "scene.body.cube.projection_scale"),
        ("scene.body", {"kind": "markers", "offsets_m": [[HUGE, 0.0]]},
         "scene.body.markers.offsets_m.0.0"),
        ("scene.motion", {"kind": "circle", "radius_m": HUGE}, "scene.motion.circle.radius_m"),
        ("scene.motion", {"kind": "circle", "radius_m": 1.0, "revolutions": HUGE},
         "scene.motion.circle.revolutions"),
        ("scene.motion", {"kind": "line", "start_m": [0, 0], "end_m": [HUGE, 0],
                          "rotation_rate_rad_s": 1.0}, "scene.motion.line.end_m.0"),
        ("scene.motion", {"kind": "line", "start_m": [0, 0], "end_m": [1, 0],
                          "rotation_rate_rad_s": HUGE}, "scene.motion.line.rotation_rate_rad_s"),
        ("scene.motion", {"kind": "random_walk", "step_std_m": HUGE},
         "scene.motion.random_walk.step_std_m"),
        ("scene.motion", EXPLICIT_HUGE, "scene.motion.explicit.positions_m.0.0.0"),
        ("scene.cameras", [{"position_m": [HUGE, 0.0]}], "scene.cameras.0.position_m.0"),
        ("scene.cameras", [{"position_m": [0.0, 1.0], "max_range_m": HUGE}],
         "scene.cameras.0.max_range_m"),
        ("scene.cameras", [{"position_m": [0.0, 1.0], "heading_rad": HUGE}],
         "scene.cameras.0.heading_rad"),
        ("scene.cameras", [{"position_m": [0.0, 1.0], "fov_rad": 7.0}], "scene.cameras.0.fov_rad"),
        ("scene.obstacles", [{"start_m": [0, 0], "end_m": [0, HUGE]}],
         "scene.obstacles.0.end_m.1"),
    ],
)
def test_magnitudes_beyond_the_limits_are_rejected_naming_the_field(path, value, loc):
    assert loc in [name for name, _ in _locs(_with(path, value))]


def test_recorded_bearings_and_truth_are_bounded():
    cameras = [{"position_m": [0.0, 15.0]}, {"position_m": [15.0, 0.0]}]
    recording = {"bearings_rad": [[[HUGE, 0.1]], [[0.1, 0.2]]], "truth_m": [[[0, 0]], [[0, HUGE]]]}
    locs = [name for name, _ in _locs({"scene": {"cameras": cameras, "recording": recording}})]
    assert "scene.recording.bearings_rad.0.0.0" in locs
    assert "scene.recording.truth_m.1.0.1" in locs


def test_values_at_the_limits_are_accepted():
    spec = RunSpec.model_validate(
        {
            "scene": {
                "preset": "seed-cube",
                "frames": limits.MIN_FRAMES,
                "frame_period_s": limits.MAX_FRAME_PERIOD_S,
                "noise_std_rad": limits.MAX_BEARING_NOISE_STD_RAD,
                "body": {"kind": "cube", "edge_m": limits.MAX_DISTANCE_M},
            },
            "filter": {
                "process_noise_m": limits.MAX_DISTANCE_M,
                "accel_noise_m_s2": limits.MAX_ACCELERATION_M_S2,
            },
            "radii_mm": [limits.MAX_RADIUS_MM] * limits.MAX_RADII,
        }
    )
    assert spec.scene.body == CubeBody(edge_m=limits.MAX_DISTANCE_M)
    assert SceneSpec.model_validate({"preset": "seed-cube", "frame_period_s": 1e-6})


@pytest.mark.parametrize(
    ("path", "value", "loc"),
    [
        ("scene.cameras", [{"position_m": [float(i), 20.0]} for i in range(2000)],
         "scene.cameras"),
        ("scene.obstacles",
         [{"start_m": [float(i), 1.0], "end_m": [float(i), 2.0]} for i in range(20000)],
         "scene.obstacles"),
        ("scene.body", {"kind": "markers", "offsets_m": [[0.001 * i, 0.0] for i in range(2000)]},
         "scene.body.markers.offsets_m"),
        ("scene.frames", 200_000, "scene.frames"),
        ("scene.motion", {"kind": "waypoints", "points_m": [[0.0, 0.0]] * 20000},
         "scene.motion.waypoints.points_m"),
        ("filter.prior_mean_m", [[0.0, 0.0]] * 2000, "filter.prior_mean_m"),
    ],
)
def test_list_sizes_beyond_the_limits_are_rejected(path, value, loc):
    assert loc in [name for name, _ in _locs(_with(path, value))]


def test_radii_are_bounded():
    assert ("radii_mm", "too_long") in _locs({**BASE, "radii_mm": [100.0] * 20000})
    assert ("radii_mm.0", "less_than_equal") in _locs({**BASE, "radii_mm": [HUGE]})


def test_work_units_count_cameras_and_obstacles():
    spec = RunSpec.model_validate(BASE)  # 50 particles, 8 markers, 5 cameras, 3 obstacles
    assert work_units(spec) == 50 * 8 * 5 * 20 + 8 * 5 * 3 * 20
    many_cameras = RunSpec.model_validate(
        _with("scene.cameras", [{"position_m": [float(i), 20.0]} for i in range(200)])
    )
    assert work_units(many_cameras) == 40 * work_units(spec)
    recording = RunSpec.model_validate(
        {"scene": {"preset": "seed-cube", "recording": {"bearings_rad": [[[0.1] * 5] * 2] * 4}},
         "filter": {"particles": 50, "prior_mean_m": [[0, 0], [1, 1]]}}
    )
    assert work_units(recording) == 50 * 2 * 5 * 4  # nothing simulated: no occlusion term


def test_work_units_count_one_likelihood_per_marker_for_methods_without_particles():
    kalman = RunSpec.model_validate(_with("filter", {"method": "ekf"}))
    assert work_units(kalman) == 8 * 5 * 20 + 8 * 5 * 3 * 20
    lab = {"scene": {"preset": "lab-8-cams", "frames": 20}}
    rigid_3d = RunSpec.model_validate({**lab, "filter": {"method": "rigid"}})
    assert work_units(rigid_3d) == 8 * 8 * 20  # the SE(3) Kalman filter; no occluders
    particles_3d = RunSpec.model_validate({**lab, "filter": {"particles": 50}})
    assert work_units(particles_3d) == 50 * work_units(rigid_3d)


def test_budget_names_the_larger_term_and_is_checked_once_by_check_budget():
    spec = RunSpec.model_validate(BASE)
    units = work_units(spec)
    assert check_budget(spec, units) == units
    with pytest.raises(SpecError) as error:
        check_budget(spec, units - 1)
    assert error.value.field == "filter.particles"
    assert "50 x 8 x 5 x 20 + 8 x 5 x 3 x 20" in error.value.message
    walls = [{"start_m": [0.01 * i, 1.0], "end_m": [0.01 * i, 2.0]} for i in range(1000)]
    blocked = RunSpec.model_validate(_with("scene.obstacles", walls))
    with pytest.raises(SpecError) as error:
        check_budget(blocked, 500_000)
    assert error.value.field == "scene.obstacles"
    check_runnable(blocked)  # the budget is not checked again there
    with pytest.raises(SpecError):
        run(blocked, max_work_units=500_000)


def test_a_spec_beyond_the_limits_fails_instead_of_succeeding_with_null_metrics():
    # Specs that escaped validation (stored before the limits, or built without it).
    scene = SceneSpec.model_validate({"preset": "seed-cube", "frames": 20})
    walk = RandomWalkMotion.model_construct(
        kind="random_walk", start_m=(0.0, 0.0), step_std_m=1e308, seed=0
    )
    with pytest.raises(NonFiniteResult, match=r"scene\.body and scene\.motion"):
        build_scene(scene.model_copy(update={"motion": walk}))
    huge_cube = CubeBody.model_construct(
        kind="cube", edge_m=HUGE, projection_scale=0.5, projection_angle_rad=math.pi / 6
    )
    spec = RunSpec.model_validate(BASE)
    huge = spec.model_copy(update={"scene": scene.model_copy(update={"body": huge_cube})})
    with pytest.raises(NonFiniteResult, match="marker 1 at frame 0"):
        run(huge)  # was: "succeeded" with every ERM null


def _summary(row: dict) -> RunSummary:
    return RunSummary.model_validate(
        {"markers": [row], "hypothesis_holds": True, "hypothesis_violations": []})


def test_overflowing_metrics_are_an_error():
    require_finite_metrics(_summary({"marker": 1, "frames_evaluated": 0,
                                     **dict.fromkeys(FINITE_METRICS)}))
    row = {"marker": 2, "frames_evaluated": 20, "mean_error_mm": 1e300,
           "std_error_mm": math.inf, "max_error_mm": 1e301, "rmse_mm": math.inf}
    with pytest.raises(NonFiniteResult, match="std_error_mm of marker 2 is inf"):
        require_finite_metrics(_summary(row))


def test_a_non_finite_estimate_where_the_truth_is_known_is_an_error():
    spec = RunSpec.model_validate(BASE)
    scene = build_scene(spec.scene)
    estimates = np.array(scene.truth_m, copy=True)
    require_finite(scene, estimates, "filter.method 'bootstrap'")  # finite: fine
    estimates[7, 2] = (np.inf, np.nan)
    with pytest.raises(NonFiniteResult) as error:
        require_finite(scene, estimates, "filter.method 'bootstrap'")
    message = str(error.value)
    assert "filter.method 'bootstrap'" in message and "marker 3 at frame 7" in message
    # Where the truth itself is unknown nothing is scored, so nothing is required there.
    unknown = scene.truth_m.copy()
    unknown[7, 2] = np.nan
    require_finite(type(scene)(**{**vars(scene), "truth_m": unknown}), estimates, "x")


def test_a_successful_run_with_truth_has_finite_metrics():
    result = run(RunSpec.model_validate(BASE))
    for marker in result.summary["markers"]:
        assert all(
            marker[key] is not None and math.isfinite(marker[key])
            for key in ("mean_error_mm", "std_error_mm", "max_error_mm", "p_within_100mm")
        ), marker


@pytest.mark.parametrize("method", ["bootstrap", "ekf", "rigid"])
def test_a_run_at_the_extreme_accepted_dynamics_succeeds_with_finite_metrics(method):
    spec = RunSpec.model_validate(
        {
            "scene": {"preset": "seed-cube", "frames": 10,
                      "frame_period_s": limits.MAX_FRAME_PERIOD_S},
            "filter": method_fields({  # each method gets those of these fields it takes
                "method": method,
                "particles": 50,
                "motion_model": "constant_velocity",
                "accel_noise_m_s2": limits.MAX_ACCELERATION_M_S2,
                "prior_velocity_std_m_s": limits.MAX_SPEED_M_S,
                "angular_accel_noise_rad_s2": limits.MAX_ANGULAR_ACCELERATION_RAD_S2,
            }),
        }
    )
    summary = run(spec).summary  # require_finite_metrics would have raised
    assert all(math.isfinite(m["mean_error_mm"]) for m in summary["markers"])
