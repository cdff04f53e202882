import pytest

from engine.studies import STUDIES, apply_overrides, run_study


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
