"""The long marker CSV: one row per (frame, marker) sample.

Columns ``frame,time_s,marker,x_mm,y_mm,z_mm,visible`` (what ``engine.recordings`` reads and
``../shared/realdata/Eb015pi_markers.csv`` holds), plus ``filled`` (0/1) and ``std_mm`` (the
posterior std of a computed sample, empty where none) on write. A missing sample has empty
x/y/z and ``visible`` 0; ``visible`` is 1 wherever the row has a position, filled or measured
(so ``engine.recordings.load_marker_csv`` reads a repaired file's positions too), and
``filled`` says which.

Reading: markers keep their order of first appearance (as in ``engine.recordings``); the frame
numbers give the rows (a frame absent from the file is a row of NaN), the rate is
``(last frame - first frame) / (last time - first time)`` (``rate_hz`` overrides it, and is
needed for a one-frame file). ``engine.recordings.load_marker_csv`` is not reused: it keeps
neither the frame numbers nor the extra columns, and reads paths only.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from engine.formats.recording import FormatError, MarkerRecording, build, check_frame_span

COLUMNS = ("frame", "time_s", "marker", "x_mm", "y_mm", "z_mm", "visible")
REPAIR_COLUMNS = ("filled", "std_mm")


def read_csv(source: str | Path | bytes, rate_hz: float | None = None) -> MarkerRecording:
    """The markers of a long CSV (a path, or the file's bytes)."""
    name = "<bytes>" if isinstance(source, bytes) else str(source)
    try:
        raw = source if isinstance(source, bytes) else Path(source).read_bytes()
    except OSError as error:
        raise FormatError(name, f"cannot read the file ({error.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(name, "not a text (UTF-8) file") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    header = reader.fieldnames or []
    absent = [c for c in COLUMNS[:6] if c not in header]
    if absent:
        raise FormatError(name, f"missing column(s) {', '.join(absent)} (header {header})")
    has_filled, has_std = "filled" in header, "std_mm" in header
    names: dict[str, int] = {}
    times: dict[int, float] = {}
    rows: list[tuple[int, int, float, float, float, bool, float]] = []
    for line, row in enumerate(reader, start=2):
        try:
            frame = int(row["frame"])
            times[frame] = float(row["time_s"])
            label = (row["marker"] or "").strip()
            if not label:
                raise ValueError("empty marker name")
            marker = names.setdefault(label, len(names))
            cells = (row["x_mm"], row["y_mm"], row["z_mm"])
            seen = row.get("visible", "1") not in ("0", "0.0") and all(cells)
            x, y, z = (float(c) for c in cells) if seen else (np.nan,) * 3
            filled = has_filled and (row["filled"] or "0").strip() in ("1", "1.0", "true", "True")
            std = float(row["std_mm"]) if has_std and (row["std_mm"] or "").strip() else np.nan
        except (TypeError, ValueError) as error:
            raise FormatError(name, f"line {line}: {error}") from None
        rows.append((frame, marker, x, y, z, filled and seen, std if seen else np.nan))
    if not rows:
        raise FormatError(name, "no sample rows")
    first, last = min(times), max(times)
    check_frame_span(name, first, last, len(times))
    rate = rate_hz if rate_hz is not None else _rate(times, name)
    table = np.array(rows, dtype=float)
    t_index = table[:, 0].astype(int) - first
    m_index = table[:, 1].astype(int)
    count = np.zeros((last - first + 1, len(names)), dtype=int)
    np.add.at(count, (t_index, m_index), 1)
    if (count > 1).any():
        t, m = np.argwhere(count > 1)[0]
        raise FormatError(name, f"marker {list(names)[m]} appears twice in frame {first + t}")
    positions = np.full((last - first + 1, len(names), 3), np.nan)
    positions[t_index, m_index] = table[:, 2:5] / 1000.0
    filled_mask = None
    if has_filled:
        filled_mask = np.zeros(count.shape, dtype=bool)
        filled_mask[t_index, m_index] = table[:, 5] > 0
    std_m = None
    if has_std:
        std_m = np.full(count.shape, np.nan)
        std_m[t_index, m_index] = table[:, 6] / 1000.0
    return build(
        name,
        labels=tuple(names),
        rate_hz=rate,
        positions_m=positions,
        first_frame=first,
        filled=filled_mask,
        std_m=std_m,
    )


def _rate(times: dict[int, float], name: str) -> float:
    first, last = min(times), max(times)
    if last == first:
        raise FormatError(name, "one frame only: the rate cannot be read from it (give rate_hz)")
    span = times[last] - times[first]
    if not span > 0:
        raise FormatError(name, "time_s does not increase with the frame number")
    rate = (last - first) / span
    rounded = round(rate, 3)
    return rounded if abs(rate - rounded) <= 1e-6 * rate else rate


def csv_bytes(recording: MarkerRecording) -> bytes:
    """The long CSV of ``recording`` (``filled`` and ``std_mm`` columns included)."""
    out = io.StringIO()
    out.write(",".join(COLUMNS + REPAIR_COLUMNS) + "\n")
    positions_mm = (recording.positions_m * 1000.0).tolist()
    filled = recording.filled
    std_mm = (recording.std_m * 1000.0).tolist() if recording.std_m is not None else None
    for t in range(recording.frames):
        lead = f"{recording.first_frame + t},{t / recording.rate_hz:.9f},"
        for m, label in enumerate(recording.labels):
            x, y, z = positions_mm[t][m]
            if math.isnan(x):
                out.write(f"{lead}{_quote(label)},,,,0,0,\n")
                continue
            flag = 1 if filled is not None and filled[t, m] else 0
            std = "" if std_mm is None or math.isnan(std_mm[t][m]) else repr(std_mm[t][m])
            out.write(f"{lead}{_quote(label)},{x!r},{y!r},{z!r},1,{flag},{std}\n")
    return out.getvalue().encode()


def _quote(label: str) -> str:
    if any(c in label for c in ',"\n\r'):
        return '"' + label.replace('"', '""') + '"'
    return label
