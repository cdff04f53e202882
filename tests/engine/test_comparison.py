"""The EKF / UKF / bootstrap comparison study on the MOCAP presets."""

from __future__ import annotations

import pytest

from engine.comparison import (
    COMPARE_METHODS,
    COMPARE_POINTS,
    COMPARE_PRESETS,
    compare_study,
    format_comparison,
)


def _small(**kwargs: object) -> list[dict[str, object]]:
    return compare_study(repeats=2, particles=200, frames=25,
                         presets=("seed-cube", "corridor-5-cams"), **kwargs)  # type: ignore[arg-type]


def test_rows_per_preset_method_and_marker() -> None:
    calls: list[tuple[int, int]] = []
    table = _small(progress=lambda done, total: calls.append((done, total)))
    assert len(table) == 2 * len(COMPARE_METHODS) * (8 + 1)
    assert calls[-1] == (2 * len(COMPARE_METHODS) * 2, 2 * len(COMPARE_METHODS) * 2)
    for row in table:
        assert row["repeats"] == 2
        assert 0 < row["mean_error_mm"] <= row["max_error_mm"]
        assert 0 <= row["p_within_100mm"] <= 1 and row["mean_error_mm_std"] >= 0
        assert row["filter_runtime_s"] > 0 and row["lost_frames"] >= 0
        assert (row["particles"] == 200) == (row["method"] == "bootstrap")
    overall = [r for r in table if r["marker"] == "all"]
    assert {(r["preset"], r["method"]) for r in overall} == {
        (p, m) for p in ("seed-cube", "corridor-5-cams") for m in COMPARE_METHODS
    }
    for r in overall:
        markers = [x for x in table if x["preset"] == r["preset"] and x["method"] == r["method"]
                   and x["marker"] != "all"]
        assert r["mean_error_mm"] == pytest.approx(
            sum(x["mean_error_mm"] for x in markers) / len(markers))


def test_the_same_seeds_give_the_same_numbers() -> None:
    first, second = _small(), _small()
    for a, b in zip(first, second, strict=True):
        for key in ("mean_error_mm", "p_within_100mm", "max_error_mm", "lost_frames"):
            assert a[key] == b[key]


def test_divergence_shows_in_the_numbers_not_as_an_exception() -> None:
    """Started 3 m off with a confident prior, the EKF locks onto a wrong track: the study
    reports large errors and lost frames instead of raising."""
    table = compare_study(repeats=1, particles=200, frames=40, presets=("seed-cube",),
                          methods=("ekf",),
                          filter_overrides={"prior_offset_m": (3.0, -3.0), "prior_std_m": 0.01,
                                            "process_noise_m": 0.01})
    overall = next(r for r in table if r["marker"] == "all")
    assert overall["mean_error_mm"] > 1000 and overall["lost_frames"] > 10
    assert overall["p_within_100mm"] < 0.1


def test_study_points_cover_presets_and_methods() -> None:
    assert [v for v, _ in COMPARE_POINTS] == [
        f"{p} {m}" for p in COMPARE_PRESETS for m in COMPARE_METHODS
    ]
    assert COMPARE_POINTS[0][1] == {"scene": {"preset": "seed-cube"}, "filter.method": "ekf"}


def test_repeats_must_be_positive() -> None:
    with pytest.raises(ValueError, match="repeats"):
        compare_study(repeats=0)


def test_registered_as_the_compare_study() -> None:
    from engine.studies import STUDIES

    assert STUDIES["compare"].points == COMPARE_POINTS
    assert STUDIES["compare"].parameter == "run"


def test_3d_presets_compare_against_triangulate_and_spline_first() -> None:
    """Issue 13: triangulate + spline is a row in every comparison on a 3D preset (first, the
    reference); planar presets have no triangulation and keep their rows."""
    from engine.comparison import REFERENCE_3D, compare_rows

    for preset in COMPARE_PRESETS:
        assert compare_rows(preset) == [(m, {"method": m}) for m in COMPARE_METHODS]
    for preset in ("lab-8-cams", "lab-8-cams-occluded", "seed-cube-3d"):
        rows = compare_rows(preset)
        assert rows[0] == REFERENCE_3D == (
            "triangulate + spline", {"method": "triangulate", "gap_fill": "spline"})
        assert [label for label, _ in rows[1:]] == list(COMPARE_METHODS)
    table = compare_study(repeats=1, particles=100, frames=15, presets=("lab-8-cams",))
    overall = [r for r in table if r["marker"] == "all"]
    assert [r["method"] for r in overall] == ["triangulate + spline", *COMPARE_METHODS]
    assert [r["particles"] for r in overall] == [None, None, None, 100]
    # the reference row is the triangulate + spline run itself
    from engine.run import run
    from engine.spec import RunSpec

    direct = run(RunSpec.model_validate({
        "scene": {"preset": "lab-8-cams", "frames": 15},
        "filter": {"method": "triangulate", "gap_fill": "spline"}, "seed": 0,
    })).summary["markers"]
    reference = [r for r in table if r["method"] == "triangulate + spline" and r["marker"] != "all"]
    assert [r["mean_error_mm"] for r in reference] == [m["mean_error_mm"] for m in direct]
    assert 0 < overall[0]["mean_error_mm"] < 5.0  # sub-millimetre triangulation, 8 cameras
    text = format_comparison(table)
    assert "lab-8-cams       triangulate + spline" in text


def test_the_compare_study_on_a_3d_preset_has_the_reference_row() -> None:
    """``study compare --preset lab-8-cams``: the reference first; every run valid (the
    reference and the Kalman filters get no particles from the base, the bootstrap does)."""
    from engine.studies import STUDIES, check_study, default_base, run_study, study_on_preset

    study = study_on_preset(STUDIES["compare"], "lab-8-cams")
    assert [label for label, _ in study.points] == [
        "lab-8-cams triangulate + spline", *(f"lab-8-cams {m}" for m in COMPARE_METHODS)
    ]
    base = default_base(100, preset="lab-8-cams")
    base["scene"]["frames"] = 12
    check_study(study, base=base)
    bodies = [job.body["filter"] for job in study.as_sweep({**base, "seed": 0}).jobs(1)]
    assert bodies == [{"method": "triangulate", "gap_fill": "spline"}, {"method": "ekf"},
                      {"method": "ukf"}, {"method": "bootstrap", "particles": 100}]
    rows = run_study(study, repeats=1, particles=100, base=base)
    assert [row["run"] for row in rows] == [label for label, _ in study.points]
    assert rows[0]["worst_mean_error_mm"] < 5.0
    # planar presets: the methods only, as before
    planar = study_on_preset(STUDIES["compare"], "corridor-5-cams")
    assert [label for label, _ in planar.points] == [
        f"corridor-5-cams {m}" for m in COMPARE_METHODS
    ]
