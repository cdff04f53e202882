import pytest
from pydantic import ValidationError

from engine.errors import SpecError
from engine.spec import MAX_SEED
from engine.studies import STUDIES, apply_overrides, check_study, run_study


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
        assert all(m["mean_error_mm"] > 0 and m["mean_error_mm_std"] >= 0 for m in row["markers"])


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
