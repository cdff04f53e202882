import math

import pytest
from pydantic import ValidationError

from engine.errors import SpecError
from engine.spec import MAX_SEED, METHOD_FIELDS, RunSpec, method_fields
from engine.studies import (
    NOISE_LEVELS_PX,
    PARTICLE_COUNTS,
    PRESET_STUDIES,
    STUDIES,
    NotASweepError,
    Study,
    apply_overrides,
    check_study,
    default_base,
    run_study,
    study_on_preset,
)
from engine.sweeps import mean_std
from engine.thesis_reference import THESIS_TABLES


def test_apply_overrides_sets_dotted_paths_without_touching_the_base():
    base = {"scene": {"preset": "seed-cube"}, "filter": {"particles": 10}}
    spec = apply_overrides(base, {"filter.particles": 50, "scene.noise_std_rad": 0.1, "seed": 3})
    assert spec == {
        "scene": {"preset": "seed-cube", "noise_std_rad": 0.1},
        "filter": {"particles": 50},
        "seed": 3,
    }
    assert base == {"scene": {"preset": "seed-cube"}, "filter": {"particles": 10}}


def test_thesis_studies_are_registered():
    assert set(STUDIES) >= {"noise", "particles", "obstacles", "cameras"}
    assert [v for v, _ in STUDIES["particles"].points] == [100, 500, 1000, 5000, 10000, 50000]


@pytest.mark.parametrize("name", ["obstacles", "cameras"])
def test_study_rows(name):
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "filter": {"particles": 100}}
    study = STUDIES[name]
    # Obstacle and camera points replace the scene: keep their frames small too.
    points = [
        (v, {k: ({**o, "frames": 30} if isinstance(o, dict) else o) for k, o in ov.items()})
        for v, ov in study.points
    ]
    small = type(study)(study.name, study.parameter, points, study.description)
    rows = run_study(small, repeats=2, base=base)
    assert len(rows) == len(study.points)
    for row in rows:
        assert row["repeats"] == 2 and len(row["markers"]) == 8
        assert row["filter_runtime_s"] > 0
        assert all(m["mean_error_mm"] > 0 and m["mean_error_mm_std"] > 0 for m in row["markers"])


def test_repeats_must_be_positive():
    with pytest.raises(ValueError, match="repeats"):
        run_study(STUDIES["noise"], repeats=0)


def test_rows_carry_the_count_check_and_the_observability_check():
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "filter": {"particles": 100}}
    co_located = {"preset": "seed-cube", "frames": 30, "obstacles": [],
                  "cameras": [{"position_m": [0.0, -15.0]}] * 5}
    corridor = {"preset": "corridor-5-cams", "frames": 120}
    study = STUDIES["cameras"]
    small = type(study)(
        "cameras", "preset",
        [("seed-cube", {}), ("co-located", {"scene": co_located}),
         ("corridor-5-cams", {"scene": corridor})],
        "both checks",
    )
    spread, co, broken = run_study(small, repeats=2, base=base)
    assert spread["hypothesis_holds"] and spread["observable_holds"]
    assert spread["hypothesis_violation_frames"] == spread["observability_violation_frames"] == 0
    # Five cameras at one point: the thesis' count holds, the geometry does not.
    assert co["hypothesis_holds"] and not co["observable_holds"]
    assert co["hypothesis_violation_frames"] == 0 and co["observability_violation_frames"] == 30
    assert all(m["unobservable_frames"] == 30 for m in co["markers"])
    # Fewer than 2 cameras: neither holds (a marker seen once is not observable either).
    assert not broken["hypothesis_holds"] and not broken["observable_holds"]
    assert 0 < broken["hypothesis_violation_frames"] <= broken["observability_violation_frames"]


def test_every_run_is_validated_before_the_first_starts():
    study = STUDIES["particles"]
    bad = type(study)("particles", "particles",
                      [(10, {"filter.particles": 10}), (0, {"filter.particles": 0})], "bad")
    calls: list[tuple[int, int]] = []
    with pytest.raises(ValidationError) as error:
        run_study(bad, repeats=1, progress=lambda done, total: calls.append((done, total)))
    assert error.value.errors()[0]["loc"] == ("filter", "particles")
    assert calls == []  # point 10 did not run before point 0 was rejected


def test_the_check_covers_every_repeat_without_building_them():
    check_study(STUDIES["noise"], repeats=10**9)  # two specs per point, not 4e9
    with pytest.raises(SpecError) as error:
        check_study(STUDIES["noise"], seed=MAX_SEED - 1, repeats=3)  # the last seed overflows
    assert error.value.field == "seed" and str(MAX_SEED + 1) in error.value.message
    check_study(STUDIES["noise"], seed=MAX_SEED - 2, repeats=3)


def _flat_spec(base: dict, overrides: dict, seed: int) -> dict:
    """A point's spec as the study defines it: object overrides stand for their fields."""
    spec = apply_overrides(base, {"seed": seed})
    for key, value in overrides.items():
        if isinstance(value, dict):
            for inner, leaf in value.items():
                spec = apply_overrides(spec, {f"{key}.{inner}": leaf})
        else:
            spec = apply_overrides(spec, {key: value})
    spec["filter"] = method_fields(spec["filter"])  # a method gets the base fields it takes
    return RunSpec.model_validate(spec).model_dump()


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_every_study_is_a_sweep_that_runs_its_points(name):
    """The contract of the registry: each study turns into {base, sweep} whose expansion is
    its points, in order, on any base (the base's other fields stay)."""
    study = STUDIES[name]
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "filter": {"particles": 100},
            "seed": 4}
    sweep = study.as_sweep(base)
    jobs = sweep.jobs(2)
    assert len(jobs) == 2 * len(study.points) and sweep.labels == [v for v, _ in study.points]
    for job in jobs:
        assert job.body["seed"] == 4 + job.repeat
        assert job.body["scene"]["frames"] == 30
        taken = METHOD_FIELDS[job.body["filter"].get("method", "bootstrap")]
        if "particles" in taken:
            assert name == "particles" or job.body["filter"]["particles"] == 100
        else:  # the compare study's Kalman filters: the base's particles do not reach them
            assert "particles" not in job.body["filter"]
        expected = _flat_spec(base, study.points[job.point][1], 4 + job.repeat)
        assert RunSpec.model_validate(job.body).model_dump() == expected
    assert all(len(values) > 1 for values in sweep.sweep.values())  # constants are in base


def test_the_obstacles_study_runs_at_the_thesis_noise_whatever_the_base():
    sweep = STUDIES["obstacles"].as_sweep(default_base(100))
    assert sweep.sweep == {"scene.preset": ["seed-cube-1-obstacle", "seed-cube-2-obstacles",
                                            "seed-cube"]}
    assert sweep.fixed == {"scene.noise_std_rad": math.pi / 540}
    assert sweep.base["scene"] == {"preset": "seed-cube", "noise_std_rad": math.pi / 540}


def test_a_beyond_method_is_swept_as_the_filter_object_over_the_base():
    sweep = STUDIES["beyond"].as_sweep(default_base(123))
    assert list(sweep.sweep) == ["scene.preset", "scene.noise_std_rad", "filter"]
    assert STUDIES["beyond"].paths() == ["scene.preset", "scene.noise_std_rad", "filter.method",
                                         "filter.smoother", "filter.motion_model"]
    assert sweep.sweep["filter"][2] == {"particles": 123, "method": "bootstrap",
                                        "motion_model": "constant_velocity", "smoother": "ffbsi"}


def test_points_that_are_no_product_are_refused():
    study = Study("bad", "x", [(1, {"filter.particles": 10, "seed": 1}),
                               (2, {"filter.particles": 20, "seed": 2})], "diagonal")
    with pytest.raises(NotASweepError, match="cartesian product"):
        study.as_sweep()
    with pytest.raises(NotASweepError, match="seed"):
        Study("bad", "x", [(1, {"seed": 1}), (2, {"filter.particles": 2})], "partial").as_sweep()


def test_rows_give_the_sample_std_across_repeats():
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "filter": {"particles": 100}}
    study = Study("noise", "noise_std_rad", [("pi/180", {"scene.noise_std_rad": math.pi / 180})],
                  "one point")
    (row,) = run_study(study, repeats=3, base=base)
    from engine.run import run

    runs = [run(RunSpec.model_validate(apply_overrides(
        base, {"scene.noise_std_rad": math.pi / 180, "seed": s}))).summary for s in range(3)]
    for m, marker in enumerate(row["markers"]):
        erms = [r["markers"][m]["mean_error_mm"] for r in runs]
        assert (marker["mean_error_mm"], marker["mean_error_mm_std"]) == mean_std(erms)
        assert marker["mean_error_mm_std"] > 0
    (single,) = run_study(study, repeats=1, base=base)
    assert single["markers"][0]["mean_error_mm_std"] is None  # one run: no spread


def test_thesis_tables_name_a_study_and_one_of_its_sweep_keys():
    """The thesis reference and the studies share their names (one definition each)."""
    for table in THESIS_TABLES:
        assert table.study in STUDIES, table.table
        sweep = STUDIES[table.study].as_sweep().sweep
        assert list(sweep) == [table.parameter], table.table  # the study's own sweep field
        assert all(p.value in sweep[table.parameter] for p in table.points), table.table


def _tiny_3d_base(method="ekf"):
    base = default_base(50, preset="lab-8-cams")
    return {**base, "scene": {**base["scene"], "frames": 15}, "filter": {"method": method}}


def test_compare_and_noise_studies_run_on_a_3d_preset():
    compare = study_on_preset(STUDIES["compare"], "lab-8-cams")
    rows = run_study(compare, base=_tiny_3d_base("bootstrap"))
    assert [r["run"] for r in rows] == [  # the reference triangulate + spline first (issue 13)
        f"lab-8-cams {m}" for m in ("triangulate + spline", "ekf", "ukf", "bootstrap")
    ]
    for row in rows:
        assert len(row["markers"]) == 8 and row["worst_mean_error_mm"] < 5.0
        assert row["min_p_within_100mm"] == 1.0
    noise = study_on_preset(STUDIES["noise"], "lab-8-cams")
    assert noise.parameter == "noise_std_px"
    rows = run_study(noise, base=_tiny_3d_base())
    erms = [r["average_mean_error_mm"] for r in rows]
    assert [r["noise_std_px"] for r in rows] == list(NOISE_LEVELS_PX)
    # Centroid noise 0.1 -> 3 px: the error grows with it (about in proportion).
    assert erms == sorted(erms) and erms[-1] > 10 * erms[0]


def test_the_particles_study_takes_a_3d_preset_and_the_others_refuse_one():
    study = study_on_preset(STUDIES["particles"], "lab-8-cams-occluded")
    sweep = study.as_sweep(default_base(preset="lab-8-cams-occluded"))
    assert sweep.base["scene"] == {"preset": "lab-8-cams-occluded"}
    assert sweep.sweep == {"filter.particles": PARTICLE_COUNTS}
    check_study(study, base=default_base(preset="lab-8-cams-occluded"))
    for name in set(STUDIES) - set(PRESET_STUDIES):
        with pytest.raises(SpecError, match="its own presets"):
            study_on_preset(STUDIES[name], "lab-8-cams")
