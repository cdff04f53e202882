"""The thesis' reference numbers: the tables as the README quotes them, and the lookups."""

from __future__ import annotations

import json
import math

import pytest

from engine.presets import PRESETS
from engine.studies import NOISE_LEVELS_RAD, PARTICLE_COUNTS
from engine.thesis_reference import THESIS_TABLES, reference_for, reference_values


def _table(number: int):
    return next(t for t in THESIS_TABLES if t.table == number)


@pytest.mark.parametrize(
    ("label", "erm_range", "p_range"),
    [  # the README's "thesis ERM mm" and "thesis P" columns of table 2
        ("pi/90", (265, 310), (12.5, 18.8)),
        ("pi/180", (161, 182), (23.6, 31.2)),
        ("pi/540", (61.6, 70.5), (70.9, 83.9)),
        ("pi/900", (38.4, 43.0), (91.0, 99.3)),
    ],
)
def test_table_2_is_what_the_readme_quotes(label, erm_range, p_range):
    point = next(p for p in _table(2).points if p.label == label)
    erm, p = point.per_marker["mean_error_mm"], point.per_marker["p_within_100mm"]
    assert len(erm) == len(p) == len(point.per_marker["std_error_mm"]) == 8
    assert min(erm) == pytest.approx(erm_range[0], abs=1) and max(erm) == pytest.approx(
        erm_range[1], abs=1)
    assert round(100 * min(p), 1) == pytest.approx(p_range[0], abs=0.05)
    assert round(100 * max(p), 1) == pytest.approx(p_range[1], abs=0.05)
    assert point.value == pytest.approx(NOISE_LEVELS_RAD[label], rel=1e-12)


def test_tables_cover_the_studies_sweeps():
    assert [p.value for p in _table(3).points] == PARTICLE_COUNTS
    assert [p.value for p in _table(4).points] == PARTICLE_COUNTS
    assert _table(4).points[3].scalar["runtime_s"] == 44.62  # the README's 44.6 s per run
    assert all(p.value in PRESETS for p in _table(5).points)
    assert _table(5).points[0].per_marker["mean_error_mm"][5] == 508.50  # M6, 5 cameras
    for table in THESIS_TABLES:
        for point in table.points:
            assert all(len(v) == 8 for v in point.per_marker.values())


def test_lookups_by_sweep_field_and_metric():
    assert reference_for("filter.particles", "mean_error_mm").table == 3
    assert reference_for("filter.particles", "runtime_s").table == 4
    assert reference_for("filter.particles", "p_within_100mm") is None
    assert reference_for("scene.noise_std_rad", "p_within_100mm").table == 2
    assert reference_for("scene.frames", "mean_error_mm") is None
    # A value that went through JSON (the dashboard's Math.PI / 540) still matches.
    noise = json.loads(json.dumps([math.pi / 540, 0.01]))
    table, numbers = reference_values("scene.noise_std_rad", "mean_error_mm", noise)
    assert table.table == 2 and numbers[0][0] == 61.64 and numbers[1] is None
    _, numbers = reference_values("filter.particles", "mean_error_mm", [100, 300, 1000])
    assert numbers[0][0] == 333.57 and numbers[1] is None and numbers[2][0] == 240.59
    assert reference_values("filter.particles", "mean_error_mm", [7, 9]) is None
    assert reference_values("filter.particles", "mean_error_mm", [True]) is None
    _, numbers = reference_values("scene.preset", "mean_error_mm", ["seed-cube", "corridor-7-cams"])
    assert numbers[0] is None and max(numbers[1]) == 96.97
