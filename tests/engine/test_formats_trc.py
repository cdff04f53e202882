"""TRC in and out (engine.formats.trc): the layout OpenSim documents, a round trip, the real
gait file through TRC, lenient reading of hand-made files, and clear errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from engine.formats import FormatError, read_markers, write_markers
from engine.formats.trc import read_trc, trc_bytes
from tests.conftest import SHARED
from tests.engine.test_formats_c3d import synthetic


def test_layout_is_the_one_opensim_documents():
    recording = synthetic(frames=30, markers=4, first_frame=7)
    lines = trc_bytes(recording, file_name="walk.trc").decode().split("\n")
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "walk.trc"]
    keys = lines[1].split("\t")
    assert keys == [
        "DataRate", "CameraRate", "NumFrames", "NumMarkers",
        "Units", "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames",
    ]  # fmt: skip
    header = dict(zip(keys, lines[2].split("\t"), strict=True))
    assert float(header["DataRate"]) == 120.0 and int(header["NumFrames"]) == 30
    assert int(header["NumMarkers"]) == 4 and header["Units"] == "mm"
    assert int(header["OrigDataStartFrame"]) == 7
    # Marker names in the first of their three columns; X1 Y1 Z1... under them; a blank row.
    assert lines[3].split("\t")[:2] == ["Frame#", "Time"]
    assert lines[3].split("\t")[2::3][:4] == list(recording.labels)
    assert lines[4].split("\t") == ["", ""] + [f"{a}{m}" for m in range(1, 5) for a in "XYZ"]
    assert lines[5] == ""
    rows = [line.split("\t") for line in lines[6:] if line]
    assert len(rows) == 30 and all(len(row) == 2 + 3 * 4 for row in rows)
    for row in rows:  # t = (f - OrigDataStartFrame) / DataRate
        assert float(row[1]) == pytest.approx((int(row[0]) - 7) / 120.0, abs=1e-6)
    t, m = np.argwhere(recording.missing)[0]
    assert rows[t][2 + 3 * m : 5 + 3 * m] == ["", "", ""]  # missing: empty fields


def test_round_trip(tmp_path):
    recording = dataclasses.replace(synthetic(), filled=None, std_m=None)
    write_markers(recording, tmp_path / "walk.trc")
    back = read_markers(tmp_path / "walk.trc")
    assert back.labels == recording.labels
    assert back.rate_hz == recording.rate_hz and back.first_frame == recording.first_frame
    assert np.array_equal(back.missing, recording.missing)
    np.testing.assert_allclose(back.positions_m, recording.positions_m, rtol=1e-15, atol=1e-18)
    assert back.filled is None and back.std_m is None  # TRC has no place for them


def test_real_gait_through_trc(tmp_path):
    path = SHARED / "realdata" / "Eb015pi.c3d"
    if not path.is_file():
        pytest.skip(f"the real captures are not at {path.parent} (../shared/realdata)")
    recording = read_markers(path)
    back = read_trc(trc_bytes(recording))
    assert back.labels == recording.labels and back.frames == 450
    np.testing.assert_allclose(back.positions_m, recording.positions_m, rtol=1e-15)


def test_lenient_reading():
    text = (
        "PathFileType 4 (X/Y/Z) hand.trc\n"
        "DataRate CameraRate NumFrames NumMarkers Units\n"
        "60 60 3 2 m\n"
        "Frame# Time A B\n"
        "X1 Y1 Z1 X2 Y2 Z2\n"
        "1 0.0 1 2 3 4 5 6\n"
        "2 0.0167 1 2 3 NaN NaN NaN\n"
        "4 0.05 1 2 3\n"
    )
    recording = read_trc(text.encode())
    assert recording.labels == ("A", "B") and recording.rate_hz == 60.0
    assert recording.frames == 4  # frame 3 is absent: a row of NaN
    assert recording.missing.tolist() == [
        [False, False],
        [False, True],
        [True, True],
        [False, True],
    ]
    assert recording.positions_m[0, 1].tolist() == [4.0, 5.0, 6.0]  # metres kept as metres


def test_errors_name_what_is_wrong():
    good = trc_bytes(synthetic(frames=5, markers=2)).decode()
    lines = good.split("\n")
    with pytest.raises(FormatError, match="NumMarkers"):
        read_trc(
            "\n".join([*lines[:2], lines[2].replace("\t2\tmm", "\t3\tmm"), *lines[3:]]).encode()
        )
    with pytest.raises(FormatError, match="line 7"):
        read_trc("\n".join([*lines[:6], "1\t0.0\tx\t1\t2", *lines[7:]]).encode())
    with pytest.raises(FormatError, match="Units"):
        read_trc(good.replace("\tmm\t", "\tinch\t").encode())
    with pytest.raises(FormatError, match="not a TRC"):
        read_trc(b"PathFileType\n")
    with pytest.raises(FormatError, match="no data rows"):
        read_trc("\n".join(lines[:6]).encode())
    with pytest.raises(FormatError, match="UTF-8"):
        read_trc(Path(__file__).read_bytes()[:0] + b"PathFileType\xff\n" * 6)


def test_opensim_style_header_with_trailing_tabs_and_crlf():
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tsubject01_walk1.trc\t\t\t\t\t\t\t",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame"
        "\tOrigNumFrames\t\t\t",
        "60\t60\t2\t3\tmm\t60\t1\t2\t\t\t",
        "Frame#\tTime\tR.ASIS\t\t\tL.ASIS\t\t\tV.Sacral\t\t",
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3",
        "",
        "1\t0\t1\t2\t3\t4\t5\t6\t7\t8\t9",
        "2\t0.016667\t1\t2\t3\t\t\t\t7\t8\t9",
    ]
    recording = read_trc("\r\n".join(lines).encode())
    assert recording.labels == ("R.ASIS", "L.ASIS", "V.Sacral")
    assert recording.rate_hz == 60.0 and recording.frames == 2 and recording.first_frame == 1
    assert recording.missing.tolist() == [[False, False, False], [False, True, False]]
    np.testing.assert_allclose(recording.positions_m[0, 2], [0.007, 0.008, 0.009])


def test_frame_numbers_that_jump_are_refused():
    lines = trc_bytes(synthetic(frames=3, markers=2)).decode().split("\n")
    lines[6] = "1000000000" + lines[6][lines[6].index("\t") :]
    with pytest.raises(FormatError, match="span"):
        read_trc("\n".join(lines).encode())
    lines[6] = "inf" + lines[6][lines[6].index("\t") :]
    with pytest.raises(FormatError, match="line 7"):
        read_trc("\n".join(lines).encode())
