"""TRC (Track Row Column: Motion Analysis' marker format, OpenSim's marker input).

The layout OpenSim documents ("Marker (.trc) Files"), tab-separated::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames
    100.0  100.0  675  22  mm  100.0  1  675
    Frame#  Time  LABEL1  <tab>  <tab>  LABEL2 ...
    <tab>  <tab>  X1  Y1  Z1  X2  Y2  Z2 ...
    (a blank line)
    1  0.000000  x  y  z  x  y  z ...

three header lines, two rows of column labels, a blank row, then one row per frame: its frame
number, its time ``(frame - OrigDataStartFrame) / DataRate``, then each marker's x, y, z in
``Units`` (mm, cm or m). A missing sample is three empty fields (``NaN`` is read as missing
too). TRC has no place for the repair's ``filled`` mask or std: write C3D or CSV to keep them.

Reading is lenient where files in the wild differ: the blank row may be absent, a row may stop
early (its last markers missing), a file without tabs is split on whitespace, the frame numbers
give the rows (``first_frame`` is the first one; a frame absent from the file is a row of NaN).
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from engine.formats.recording import FormatError, MarkerRecording, build, check_frame_span

UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)


def read_trc(source: str | Path | bytes) -> MarkerRecording:
    """The markers of a TRC file (a path, or the file's bytes)."""
    name = "<bytes>" if isinstance(source, bytes) else str(source)
    try:
        raw = source if isinstance(source, bytes) else Path(source).read_bytes()
    except OSError as error:
        raise FormatError(name, f"cannot read the file ({error.strerror})") from None
    try:
        lines = raw.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise FormatError(name, "not a text (UTF-8) file") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FormatError(name, "not a TRC file (no PathFileType / header lines)")
    split = _splitter(lines[3])
    keys, values = split(lines[1]), split(lines[2])
    header = {k.strip(): v.strip() for k, v in zip(keys, values, strict=False)}
    try:
        rate = float(header["DataRate"])
        units = header.get("Units", "mm").lower()
        declared = int(header["NumMarkers"]) if header.get("NumMarkers") else None
    except (KeyError, ValueError) as error:
        raise FormatError(name, f"header line 3: bad or missing {error}") from None
    if units not in UNIT_M:
        raise FormatError(name, f"Units {units!r} is not one of mm, cm, m")
    label_row = split(lines[3])
    if len(label_row) < 2 or label_row[0].strip() != "Frame#":
        raise FormatError(name, "line 4 does not start with Frame#, Time")
    tabbed = "\t" in lines[3]  # tabs: a name then two empty cells; else one name per marker
    names = label_row[2::3] if tabbed else label_row[2:]
    labels = [label.strip() for label in names if label.strip()]
    if declared is not None and declared != len(labels):
        raise FormatError(name, f"NumMarkers is {declared} but line 4 names {len(labels)} markers")
    width = 3 * len(labels)
    frames: list[int] = []
    values_mm: list[list[float]] = []
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = split(line)
        try:
            frames.append(int(float(cells[0])))
            row = [_number(c) for c in cells[2 : 2 + width]]
        except (ValueError, IndexError, OverflowError) as error:
            raise FormatError(name, f"line {number}: {error}") from None
        values_mm.append(row + [math.nan] * (width - len(row)))
    if not frames:
        raise FormatError(name, "no data rows")
    first, last = min(frames), max(frames)
    if len(set(frames)) != len(frames):
        raise FormatError(name, "a frame number appears twice")
    check_frame_span(name, first, last, len(frames))
    positions = np.full((last - first + 1, len(labels), 3), np.nan)
    positions[np.asarray(frames) - first] = (
        np.asarray(values_mm, dtype=float).reshape(len(frames), len(labels), 3) * UNIT_M[units]
    )
    partial = np.isnan(positions).any(axis=2)
    positions[partial] = np.nan  # a sample with an empty coordinate is not measured
    return build(name, labels=tuple(labels), rate_hz=rate, positions_m=positions, first_frame=first)


def _splitter(sample: str) -> Callable[[str], list[str]]:
    """Split on tabs, or on runs of whitespace in a file that has none."""
    if "\t" in sample:
        return lambda line: line.rstrip("\r\n").split("\t")
    return lambda line: re.split(r"\s+", line.strip())


def _number(cell: str) -> float:
    cell = cell.strip()
    if not cell or cell.lower() == "nan":
        return math.nan
    return float(cell)


def trc_bytes(recording: MarkerRecording, file_name: str = "markers.trc") -> bytes:
    """The TRC file of ``recording``, in millimetres (positions only)."""
    out = io.StringIO()
    count = recording.frames
    rate = repr(recording.rate_hz)
    out.write(f"PathFileType\t4\t(X/Y/Z)\t{file_name}\n")
    out.write("\t".join(HEADER_KEYS) + "\n")
    out.write(
        f"{rate}\t{rate}\t{count}\t{recording.markers}\tmm\t{rate}\t{recording.first_frame}\t"
        f"{count}\n"
    )
    out.write("Frame#\tTime\t" + "".join(f"{label}\t\t\t" for label in recording.labels))
    out.write(
        "\n\t\t" + "\t".join(f"X{m}\tY{m}\tZ{m}" for m in range(1, recording.markers + 1)) + "\n\n"
    )
    positions_mm = (recording.positions_m * 1000.0).tolist()
    for t in range(count):
        cells = [str(recording.first_frame + t), f"{t / recording.rate_hz:.6f}"]
        for x, y, z in positions_mm[t]:
            cells.extend(("", "", "") if math.isnan(x) else (repr(x), repr(y), repr(z)))
        out.write("\t".join(cells) + "\n")
    return out.getvalue().encode()
