"""The CLI's study tables on a 3D preset (issue 13, audit gap 7): one P(<= r) column per radius
of the runs' radii_mm (3D: 5, 20 and 100 mm), in the rows (engine.studies) and in the printed
tables (engine.cli); planar studies keep their one 100 mm column."""

from __future__ import annotations

from engine.cli import _print_compact_study, _print_study
from engine.studies import Study, run_study
from tests.engine.printed_tables import printed_table

LAB = {"preset": "lab-8-cams", "frames": 15}


def test_the_cli_study_tables_have_a_column_per_radius(capsys):
    study = Study(name="tiny", parameter="particles", description="two particle counts",
                  points=[(20, {"filter.particles": 20}), (40, {"filter.particles": 40})])
    base = {"scene": LAB, "filter": {"method": "bootstrap", "smoother": "ffbsi",
                                     "smoother_trajectories": 5}}
    rows = run_study(study, repeats=1, base=base)
    for row in rows:
        assert [k for k in row if k.startswith("min_p_within")] == [
            "min_p_within_5mm", "min_p_within_20mm", "min_p_within_100mm"]
        assert [k for k in row if k.startswith("min_smoothed_p_within")] == [
            "min_smoothed_p_within_5mm", "min_smoothed_p_within_20mm",
            "min_smoothed_p_within_100mm"]
        expected = min(m["p_within_5mm"] for m in row["markers"])
        assert row["min_p_within_5mm"] == expected
    _print_compact_study(rows, "particles")
    out = capsys.readouterr().out
    header, table = printed_table(out, "particles")
    assert [h for h in header if h.startswith("min P(")] == [
        "min P(<=5mm) %", "min P(<=20mm) %", "min P(<=100mm) %"]
    cells = dict(zip(header, table[0], strict=True))
    assert cells["min P(<=20mm) %"] == f"{100 * rows[0]['min_p_within_20mm']:.1f}"
    assert "smoothed min P(<=5mm) %" in out and "smoothed min P(<=100mm) %" in out
    _print_study(rows, "particles")
    out = capsys.readouterr().out
    for radius in ("5mm", "20mm", "100mm"):  # one per-marker table per radius
        assert f"P1(<={radius}) %" in out and f"P8(<={radius}) %" in out
