"""What a 3D result reports and the CLI prints (issue 13, audit gaps 6, 7 and 13): a method that
is no particle filter in 3D (the rigid filter, the Kalman family, triangulate) carries no
particle count, resampling scheme nor ESS; the notes name what the cameras measure; the CLI's run
table has one P(<= r) column per radius of the run's radii_mm."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from engine.cli import _spec_from_args, build_parser, print_run_summary
from engine.run import run
from engine.spec import RunSpec, scene_dimension
from engine.sweeps import expand
from tests.engine.printed_tables import printed_table

FRAMES = 15
LAB = {"preset": "lab-8-cams", "frames": FRAMES}


def _summary(scene: dict, filt: dict):
    return run(RunSpec.model_validate({"scene": scene, "filter": filt})).run_summary


@pytest.mark.parametrize("method", ["rigid", "ekf", "triangulate"])
def test_a_3d_run_that_is_no_particle_filter_reports_no_particle_fields(method):
    summary = _summary(LAB, {"method": method})
    assert summary.particles is None and summary.resampling is None
    assert all(m.mean_ess is None for m in summary.markers)
    assert summary.to_json()["particles"] is None


def test_a_3d_particle_filter_reports_its_particles_and_ess():
    summary = _summary(LAB, {"method": "bootstrap", "particles": 40})
    assert summary.particles == 40 and summary.resampling == "multinomial"
    assert all(m.mean_ess is not None and 0 < m.mean_ess <= 40 for m in summary.markers)


def test_planar_kalman_results_are_unchanged():
    """Planar results keep their fields (the thesis reproduction is bit for bit)."""
    summary = _summary({"preset": "seed-cube", "frames": FRAMES}, {"method": "kf"})
    assert summary.particles == 5000 and summary.markers[0].mean_ess is not None


def test_the_notes_name_what_the_cameras_measure():
    three_d = _summary(LAB, {"method": "ekf"})
    planar = _summary({"preset": "seed-cube", "frames": FRAMES}, {"method": "ekf"})
    assert three_d.consistency is not None and planar.consistency is not None
    assert "centroids" in three_d.consistency.statistic
    assert "bearings" not in three_d.consistency.statistic
    assert "bearings" in planar.consistency.statistic
    assert three_d.pcrb is not None and planar.pcrb is not None
    assert "centroids from the cameras" in three_d.pcrb.note
    assert "bearings from the cameras" in planar.pcrb.note


def test_the_cli_run_table_has_a_column_per_radius(capsys):
    summary = _summary(LAB, {"method": "triangulate", "gap_fill": "spline"})
    assert summary.radii_mm == [5.0, 20.0, 100.0]
    print_run_summary(summary, 3)
    out = capsys.readouterr().out
    assert out.startswith("triangulate (per-frame triangulation), ")
    header, rows = printed_table(out, "marker")
    columns = [h for h in header if h.startswith("P(")]
    assert columns == ["P(<=5mm) %", "P(<=20mm) %", "P(<=100mm) %"]
    for marker, row in zip(summary.markers, rows, strict=True):
        cells = dict(zip(header, row, strict=True))
        for radius, column in zip(summary.radii_mm, columns, strict=True):
            value = marker.p_within_at(radius)
            assert value is not None and cells[column] == f"{100 * value:.1f}"


def test_the_cli_run_table_of_a_planar_run_keeps_its_one_column(capsys):
    summary = _summary({"preset": "seed-cube", "frames": FRAMES}, {"particles": 50})
    print_run_summary(summary, 2)
    header, _ = printed_table(capsys.readouterr().out, "marker")
    assert [h for h in header if h.startswith("P(")] == ["P(<=100mm) %"]


def test_cli_method_drops_the_spec_files_particle_fields_in_3d(tmp_path):
    """--method replaces a spec file's method: the file's fields the new method does not take
    in the scene's dimension do not apply (the 3D rigid filter has no particle count)."""
    path = tmp_path / "spec.json"
    path.write_text(json.dumps({"scene": LAB, "filter": {"method": "bootstrap",
                                                         "particles": 30}}))
    args = build_parser().parse_args(["run", "--spec", str(path), "--method", "rigid"])
    spec = _spec_from_args(args)
    assert spec.filter.method == "rigid" and "particles" not in spec.filter.model_fields_set
    args = build_parser().parse_args(["run", "--spec", str(path), "--method", "rigid",
                                      "--particles", "30"])
    with pytest.raises(ValidationError) as info:  # a flag that sets one is still an error
        _spec_from_args(args)
    assert info.value.errors()[0]["type"] == "not_used_by_method"


def test_a_method_sweep_over_a_3d_base_drops_what_each_method_does_not_take_there():
    """A base filter shared across methods (a batch or study sweeping filter.method): the 3D
    rigid filter gets no particle count (it would be a not_used_by_method error), the planar
    one keeps it."""
    sweep = {"filter.method": ["bootstrap", "rigid"]}
    three_d = expand({"scene": LAB, "filter": {"particles": 20}}, sweep, 1)
    assert [job.body["filter"] for job in three_d] == [
        {"particles": 20, "method": "bootstrap"}, {"method": "rigid"}]
    for job in three_d:
        RunSpec.model_validate(job.body)
    planar = expand({"scene": {"preset": "seed-cube"}, "filter": {"particles": 20}}, sweep, 1)
    assert [job.body["filter"] for job in planar] == [
        {"particles": 20, "method": "bootstrap"}, {"particles": 20, "method": "rigid"}]
    assert scene_dimension({"cameras": [{"kind": "pinhole"}]}) == 3
    assert scene_dimension({"preset": "gait-lab"}) == 3
    assert scene_dimension({"preset": "seed-cube"}) == scene_dimension(None) == 2
