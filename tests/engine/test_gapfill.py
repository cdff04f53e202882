"""engine.gapfill (the artificial-gap benchmark), the ``repair`` and ``study gapfill`` commands,
and the real gait capture Eb015pi.c3d (skipped when ../shared is absent)."""

from pathlib import Path

import numpy as np
import pytest

from engine.cli import main
from engine.formats import MarkerRecording, read_markers, write_markers
from engine.gapfill import draw_gaps, gapfill_study
from engine.repair import REPAIR_METHODS, RepairOptions
from engine.repair.clusters import detect_clusters
from tests.engine.test_repair import CLUSTERS, rigid_capture

REALDATA = Path(__file__).resolve().parents[3] / "shared" / "realdata"


def test_gaps_are_drawn_in_complete_segments_reproducibly():
    positions = rigid_capture(frames=200)
    positions[50:60, 2] = np.nan
    gaps = draw_gaps(positions, 30, 40, np.random.default_rng(1), margin=5)
    again = draw_gaps(positions, 30, 40, np.random.default_rng(1), margin=5)
    assert gaps == again and len(gaps) == 40
    for gap in gaps:
        window = positions[gap.start - 5 : gap.start + 30 + 5, gap.marker]
        assert gap.start >= 5 and gap.start + 35 <= 200 and np.isfinite(window).all()
    assert draw_gaps(positions, 195, 3, np.random.default_rng(1), margin=5) == []


def test_study_scores_every_method_on_the_same_gaps():
    positions = rigid_capture(seed=3, noise_m=0.0003, frames=200)
    rows = gapfill_study(positions, 50.0, gap_s=(0.4, 10.0), repeats=5, seed=2, clusters=CLUSTERS)
    by = {(r["gap_s"], r["method"], r["group"]): r for r in rows}
    for name in REPAIR_METHODS:
        assert by[(0.4, name, "all")]["gaps"] == 5 and by[(0.4, name, "cluster of 4")]["gaps"] == 5
        assert by[(10.0, name, "all")]["gaps"] == 0  # longer than the capture
        assert by[(0.4, name, "all")]["filled_fraction"] == 1.0
    assert by[(0.4, "rigid", "all")]["mean_mm"] < 2.0
    assert by[(0.4, "linear", "all")]["mean_mm"] > 5 * by[(0.4, "rigid", "all")]["mean_mm"]
    smoother = by[(0.4, "smoother", "all")]
    assert smoother["mean_mm"] < 2.0 and 0.5 < smoother["coverage_95"] <= 1.0
    assert smoother["sharpness"] > 0 and by[(0.4, "pca", "all")]["coverage_95"] is None
    again = gapfill_study(positions, 50.0, gap_s=(0.4,), repeats=5, seed=2, clusters=CLUSTERS)
    assert again == [r for r in rows if r["gap_s"] == 0.4]


def write_capture(path, positions, rate_hz=50.0, format=None):
    labels = tuple(f"M{i}" for i in range(positions.shape[1]))
    recording = MarkerRecording(labels=labels, rate_hz=rate_hz, positions_m=positions)
    write_markers(recording, path, format)


def test_repair_command_writes_a_marked_repair(tmp_path, capsys):
    truth = rigid_capture(seed=4, noise_m=0.0003)
    holed = truth.copy()
    holed[30:60, 1] = np.nan
    source, out = tmp_path / "in.c3d", tmp_path / "out.c3d"
    write_capture(source, holed)
    status = main(["repair", str(source), "--out", str(out), "--clusters", "M0,M1,M2,M3"])
    printed = capsys.readouterr().out
    assert status == 0 and "wrote" in printed and "M0+M1+M2+M3" in printed
    back = read_markers(out)
    assert back.filled is not None and back.filled[30:60, 1].all() and back.filled.sum() == 30
    assert back.std_m is not None and np.isfinite(back.std_m[30:60, 1]).all()
    assert np.abs(back.positions_m[30:60, 1] - truth[30:60, 1]).max() < 0.005


@pytest.mark.parametrize(
    "argv, message",
    [
        (["repair", "/no/such.c3d", "--out", "OUT.c3d"], "IN /no/such.c3d: no such file"),
        (["repair", "IN", "--out", "/no/dir/out.c3d"], "--out /no/dir/out.c3d"),
        (["repair", "IN", "--out", "OUT.csv", "--clusters", "M0,XX"], "unknown marker 'XX'"),
        (["repair", "IN", "--out", "OUT.csv", "--max-fill-std-mm", "0"], "--max-fill-std-mm"),
        (["repair", "IN", "--out", "OUT.txt"], "--out OUT.txt: the suffix must be one of"),
        (["study", "gapfill"], "--recording PATH is required"),
        (["study", "gapfill", "--recording", "IN", "--gap-s", "-1"], "--gap-s"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    write_capture(tmp_path / "IN", rigid_capture(), format="c3d")  # no suffix: read by content
    try:
        status = main(argv)
    except SystemExit as exit_:  # argparse's own errors
        status = exit_.code
    err = capsys.readouterr().err
    assert status == 2 and message in err and err.count("\n") == 1, err


def test_study_gapfill_command_prints_the_table(tmp_path, capsys):
    source = tmp_path / "capture.csv"
    write_capture(source, rigid_capture(seed=8, noise_m=0.0003, frames=200))
    out = tmp_path / "rows.json"
    argv = [
        "study",
        "gapfill",
        "--recording",
        str(source),
        "--gap-s",
        "0.3",
        "--repeats",
        "3",
        "--methods",
        "spline",
        "smoother",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "smoother" in printed and "95% cover" in printed and out.is_file()


@pytest.fixture(scope="module")
def eb015pi():
    path = REALDATA / "Eb015pi.c3d"
    if not path.is_file():
        pytest.skip(f"the shared real data is absent ({path})")
    return read_markers(path)


def test_eb015pi_clusters_and_repair(eb015pi):
    found = detect_clusters(eb015pi.positions_m)
    parts = [{eb015pi.labels[i].rstrip("0123456789").upper() for i in c.markers} for c in found]
    assert all(len(p) == 1 for p in parts)  # one body part each: the file's declared clusters
    assert {p.pop() for p in parts} == {"RFT", "LFT", "RSK", "LSK", "RTH", "LTH", "PV"}
    result = REPAIR_METHODS["smoother"].repair(
        eb015pi.positions_m, eb015pi.rate_hz, [list(c.markers) for c in found], RepairOptions()
    )
    missing = eb015pi.missing
    left = sum(int(c.sum()) for c in result.still_missing_by_cause.values())
    assert int(result.filled.sum()) + left == int(missing.sum()) == 226
    assert result.filled.sum() > 150 and (result.std_m[result.filled] <= 0.010).all()


def test_eb015pi_one_second_gaps_are_filled_within_millimetres(eb015pi):
    clusters = [list(c.markers) for c in detect_clusters(eb015pi.positions_m)]
    rows = gapfill_study(
        eb015pi.positions_m,
        eb015pi.rate_hz,
        gap_s=(1.0,),
        repeats=6,
        seed=11,
        methods=["smoother", "spline"],
        clusters=clusters,
    )
    by = {(r["method"], r["group"]): r for r in rows}
    assert by[("smoother", "all")]["mean_mm"] < 6.0
    assert by[("smoother", "all")]["mean_mm"] < 0.5 * by[("spline", "all")]["mean_mm"]
    assert by[("smoother", "all")]["coverage_95"] > 0.8
