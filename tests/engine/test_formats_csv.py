"""MarkerRecording (engine.formats.recording), the long CSV (engine.formats.csv) and the
format dispatch of engine.formats."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.errors import SpecError
from engine.formats import (
    FormatError,
    Gap,
    MarkerRecording,
    detect_format,
    markers_bytes,
    read_markers,
    write_markers,
)
from engine.formats.csv import read_csv
from engine.recordings import load_marker_csv
from tests.conftest import SHARED
from tests.engine.test_formats_c3d import synthetic


@pytest.fixture(scope="module")
def realdata() -> Path:
    folder = SHARED / "realdata"
    if not (folder / "Eb015pi_markers.csv").is_file():
        pytest.skip(f"the real captures are not at {folder} (../shared/realdata)")
    return folder


def brute_force_gaps(missing: np.ndarray) -> list[Gap]:
    gaps = []
    for m in range(missing.shape[1]):
        t = 0
        while t < missing.shape[0]:
            if missing[t, m]:
                start = t
                while t < missing.shape[0] and missing[t, m]:
                    t += 1
                gaps.append(Gap(m, start, t - start))
            else:
                t += 1
    return gaps


def test_recording_properties():
    recording = synthetic(frames=90, markers=5)
    assert (recording.frames, recording.markers) == (90, 5)
    assert recording.gaps() == brute_force_gaps(recording.missing)
    assert np.array_equal(recording.missing_fraction, recording.missing.mean(axis=0))
    assert recording.time_s[3] == pytest.approx(3 / 120)
    assert Gap(1, 20, 25) in recording.gaps()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"labels": ("a", "a", "b")}, "labels"),
        ({"labels": ("a", "", "b")}, "labels"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"positions_m": np.zeros((4, 2, 3))}, "positions_m"),
        ({"positions_m": np.full((4, 3, 3), np.inf)}, "positions_m"),
        ({"filled": np.ones((4, 3), dtype=int)}, "filled"),
        ({"std_m": -np.ones((4, 3))}, "std_m"),
    ],
)
def test_recording_validation_names_the_field(change, field):
    fields = {"labels": ("a", "b", "c"), "rate_hz": 50.0, "positions_m": np.zeros((4, 3, 3))}
    with pytest.raises(SpecError) as error:
        MarkerRecording(**{**fields, **change})
    assert error.value.field == field


def test_recording_sample_consistency():
    positions = np.zeros((4, 2, 3))
    positions[1, 0, 2] = np.nan
    with pytest.raises(SpecError, match="some NaN"):
        MarkerRecording(("a", "b"), 50.0, positions)
    positions[1, 0] = np.nan
    with pytest.raises(SpecError, match="filled sample"):
        MarkerRecording(("a", "b"), 50.0, positions, filled=~np.isnan(positions[..., 0]) | True)
    std = np.zeros((4, 2))
    with pytest.raises(SpecError, match="without a position"):
        MarkerRecording(("a", "b"), 50.0, positions, std_m=std)


def test_reads_the_shared_csv_as_engine_recordings_and_the_c3d(realdata):
    recording = read_markers(realdata / "Eb015pi_markers.csv")
    reference = load_marker_csv(realdata / "Eb015pi_markers.csv")
    assert recording.labels == tuple(reference.marker_names)
    assert recording.rate_hz == 50.0 and recording.first_frame == 0
    np.testing.assert_allclose(recording.positions_m * 1000, reference.positions_mm, rtol=1e-15)
    assert recording.filled is None and recording.std_m is None
    from_c3d = read_markers(realdata / "Eb015pi.c3d")
    assert np.array_equal(recording.missing, from_c3d.missing)
    np.testing.assert_allclose(recording.positions_m, from_c3d.positions_m, atol=1e-6)


def test_round_trip_keeps_everything(tmp_path):
    recording = synthetic()
    path = tmp_path / "repaired.csv"
    write_markers(recording, path)
    back = read_markers(path)
    assert back.labels == recording.labels
    assert back.rate_hz == 120.0 and back.first_frame == recording.first_frame
    np.testing.assert_allclose(back.positions_m, recording.positions_m, rtol=1e-15, atol=1e-18)
    assert np.array_equal(back.missing, recording.missing)
    assert np.array_equal(back.filled, recording.filled)
    np.testing.assert_allclose(back.std_m, recording.std_m, rtol=1e-15)
    # engine.recordings reads the positions of a repaired file, filled ones included.
    legacy = load_marker_csv(path)
    np.testing.assert_allclose(legacy.positions_mm / 1000, recording.positions_m, rtol=1e-15)


def test_holes_rate_and_errors(tmp_path):
    text = (
        "frame,time_s,marker,x_mm,y_mm,z_mm,visible\n"
        "3,0.0,A,1,2,3,1\n3,0.0,B,4,5,6,1\n"
        "5,0.02,A,1,2,3,1\n5,0.02,B,,,,0\n"
    )
    recording = read_csv(text.encode())
    assert recording.frames == 3 and recording.first_frame == 3 and recording.rate_hz == 100.0
    assert recording.missing.tolist() == [[False, False], [True, True], [False, True]]
    one_frame = text.splitlines()[:3]
    with pytest.raises(FormatError, match="rate"):
        read_csv("\n".join(one_frame).encode())
    assert read_csv("\n".join(one_frame).encode(), rate_hz=25.0).rate_hz == 25.0
    with pytest.raises(FormatError, match="twice"):
        read_csv((text + "5,0.02,A,1,2,3,1\n").encode())
    with pytest.raises(FormatError, match="line 3"):
        read_csv(text.replace("4,5,6", "4,five,6").encode())
    with pytest.raises(FormatError, match="missing column"):
        read_csv(b"frame,time_s,marker,x_mm\n1,0,A,1\n")
    with pytest.raises(FormatError, match="span"):
        read_csv(text.replace("5,0.02,A", "900000000,0.02,A").encode())
    with pytest.raises(FormatError, match="no sample"):
        read_csv(text.splitlines()[0].encode())


def test_dispatch_by_suffix_and_content(tmp_path):
    recording = synthetic(frames=20, markers=3)
    for kind in ("csv", "trc", "c3d"):
        data = markers_bytes(recording, kind)
        assert detect_format(data) == kind
        (tmp_path / f"file.{kind}").write_bytes(data)
        (tmp_path / f"file_{kind}.dat").write_bytes(data)
        assert detect_format(tmp_path / f"file.{kind}") == kind
        assert read_markers(tmp_path / f"file_{kind}.dat").labels == recording.labels
    with pytest.raises(FormatError, match="unrecognised"):
        read_markers(b"hello, world")
    with pytest.raises(FormatError, match="unknown marker format"):
        markers_bytes(recording, "xls")
    with pytest.raises(FormatError, match="cannot read"):
        read_markers(tmp_path / "absent.dat")
