"""C3D marker files in and out, through ezc3d (C++ core, every vendor's processor type).

Reading: ``POINT:LABELS`` (+ ``LABELS2``...), ``POINT:RATE``, ``POINT:UNITS`` (mm, cm or m; blank
read as mm) converted to metres; a sample is missing (NaN) when its residual is negative, or its
three coordinates are all zero, or not finite (the C3D conventions for "invalid"); only the
residual's sign is used (ezc3d reads its value wrong, pyomeca/ezc3d#386). Analog data, force
plates and events are not read.

Writing (float C3D, ``POINT:UNITS`` "mm", ``POINT:SCALE`` -1, the header's first frame
``first_frame``):

- a measured sample: its coordinates in mm and residual 1 mm (positive: "measured"; the
  original residual is not kept);
- a filled sample: its coordinates and residual 0 (the C3D manual's "computed, not measured";
  Nexus and Mokka show it as a normal point);
- a missing sample: coordinates 0 and residual -1 (the C3D "invalid point" every reader skips).

The repair's own information goes in the parameter group ``MOCAP_PF``. A C3D parameter holds at
most 255 values per dimension and about 32 KB, so it is stored sparse, in runs:

- ``MOCAP_PF:FILLED`` (3, G) float: one column per run of filled samples, (marker number from 1 in
  ``POINT:LABELS`` order, first frame number as in the header, number of frames);
- ``MOCAP_PF:STD_RUNS`` (3, H) the runs of samples with a posterior std, and ``MOCAP_PF:STD_MM``
  their std in mm, run after run, frame after frame (padded with -1 to fill its last column);
- a list longer than one parameter holds continues in ``FILLED2``, ``STD_RUNS2``, ``STD_MM2``...
  (as ``POINT:LABELS2`` does).

The parameter section holds at most 255 blocks of 512 bytes (130 KB), so the group is kept under
``MAX_REPAIR_VALUES`` floats (3 per run plus one per std: e.g. 20,000 filled samples in 1,500
gaps); a larger repair is refused with a message pointing to the CSV format.
"""

from __future__ import annotations

import contextlib
import os
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import ezc3d
import numpy as np

from engine.formats.recording import (
    FormatError,
    Gap,
    MarkerRecording,
    build,
    mask_of,
    runs_of,
    unique_labels,
)
from engine.geometry import FloatArray

UNIT_M = {"mm": 1e-3, "millimeters": 1e-3, "cm": 1e-2, "m": 1.0, "meters": 1.0, "": 1e-3}
"""Metres per ``POINT:UNITS`` unit (lower-cased, stripped); blank is read as millimetres."""

GROUP = "MOCAP_PF"
RUNS_PER_PARAMETER = 255
"""Columns of one run parameter (a C3D dimension is one byte)."""
STD_ROWS, STD_COLUMNS = 250, 32
"""One ``STD_MM`` parameter: at most 250 x 32 floats (32,000 bytes < the 32 KB a parameter
may hold)."""
MAX_REPAIR_VALUES = 25_000
"""Floats the ``MOCAP_PF`` group may hold (100 KB of the parameter section's 130 KB)."""

C3D_MAGIC = 0x50
"""Byte 2 of every C3D file's header."""
PROCESSORS = {84: "<", 85: "<", 86: ">"}
"""Parameter-section processor type (Intel, DEC, MIPS) -> byte order of its integers."""


def is_c3d(head: bytes) -> bool:
    """Whether a file's first bytes are a C3D header (0x50 as its second byte)."""
    return len(head) >= 2 and head[1] == C3D_MAGIC


def read_c3d(source: str | Path | bytes) -> MarkerRecording:
    """The markers of a C3D file (a path, or the file's bytes); ``FormatError`` when it is
    not a readable C3D file."""
    if isinstance(source, bytes):
        with _temporary_file(source) as path:
            return _read_path(path, "<bytes>", source)
    path = Path(source)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FormatError(path, f"cannot read the file ({error.strerror})") from None
    return _read_path(path, path, data)


def write_c3d(recording: MarkerRecording, path: str | Path) -> None:
    """Write ``recording`` as a float C3D file (the conventions in the module docstring)."""
    target = Path(path)
    if target.suffix.lower() != ".c3d":
        # ezc3d appends ".c3d" to any other name: write beside and move.
        with _temporary_file(None) as temporary:
            _write_path(recording, temporary)
            os.replace(temporary, target)
        return
    _write_path(recording, target)


def c3d_bytes(recording: MarkerRecording) -> bytes:
    """The C3D file of ``recording`` as bytes."""
    with _temporary_file(None) as temporary:
        _write_path(recording, temporary)
        return temporary.read_bytes()


def check_structure(data: bytes, source: str | Path) -> None:
    """Refuse what ezc3d cannot be trusted with (it loops on a cut parameter section): the
    header's magic byte, the parameter section's place, size and processor type."""
    if len(data) < 512:
        raise FormatError(source, f"not a C3D file: {len(data)} bytes, shorter than its header")
    if not is_c3d(data):
        raise FormatError(source, "not a C3D file: the header's second byte is not 0x50")
    block = data[0]
    start = (block - 1) * 512
    if block < 2 or len(data) < start + 4:
        raise FormatError(source, f"truncated or corrupt: no parameter section at block {block}")
    blocks, processor = data[start + 2], data[start + 3]
    if processor not in PROCESSORS:
        raise FormatError(source, f"corrupt parameter section: processor type {processor}")
    if blocks < 1 or len(data) < start + blocks * 512:
        raise FormatError(
            source,
            f"truncated: the parameter section needs {start + blocks * 512} bytes, "
            f"the file has {len(data)}",
        )
    order = PROCESSORS[processor]
    points, analogs, first, last = struct.unpack(order + "4H", data[2:10])
    data_block = struct.unpack(order + "H", data[16:18])[0]
    sign_byte = {84: 15, 85: 13, 86: 12}[processor]  # POINT scale's sign (IEEE LE, VAX, IEEE BE)
    floats = bool(data[sign_byte] & 0x80)  # a negative scale: float data, 4-byte words
    frames = last - first + 1
    needed = (data_block - 1) * 512 + frames * (4 * points + analogs) * (4 if floats else 2)
    if data_block >= 2 and frames > 0 and len(data) < needed:
        raise FormatError(
            source,
            f"truncated: {frames} frames of {points} points need {needed} bytes, "
            f"the file has {len(data)}",
        )


def _read_path(path: Path, source: str | Path, data: bytes) -> MarkerRecording:
    check_structure(data, source)
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as error:  # ezc3d raises RuntimeError, OSError, IndexError...
        raise FormatError(source, f"corrupt C3D file ({error})") from None
    header = c3d["header"]["points"]
    points = np.asarray(c3d["data"]["points"], dtype=float)
    if points.ndim != 3 or points.shape[0] < 3:
        raise FormatError(source, "no 3D point data")
    markers, frames = points.shape[1], points.shape[2]
    expected = int(header["last_frame"]) - int(header["first_frame"]) + 1
    if markers > 0 and frames < expected:
        raise FormatError(source, f"truncated: {frames} of its {expected} frames are in the file")
    group = c3d["parameters"]["POINT"]
    rate = float(np.ravel(group["RATE"]["value"])[0]) if "RATE" in group else 0.0
    if not rate > 0:
        rate = float(header["frame_rate"])
    units = _string(group, "UNITS").strip().lower()
    if units not in UNIT_M:
        raise FormatError(source, f"POINT:UNITS {units!r} is not one of mm, cm, m")
    labels = _labels(group, markers)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)[0]
    xyz = points[:3].transpose(2, 1, 0) * UNIT_M[units]  # (T, M, 3)
    invalid = (
        (residuals.T < 0)
        | np.all(points[:3] == 0, axis=0).T
        | ~np.isfinite(points[:3]).all(axis=0).T
    )
    xyz[invalid] = np.nan
    filled, std_m = _repair_info(c3d["parameters"], markers, frames, int(header["first_frame"]) + 1)
    if filled is not None:
        filled &= ~invalid
    if std_m is not None:
        std_m[invalid] = np.nan
    return build(
        source,
        labels=labels,
        rate_hz=rate,
        positions_m=xyz,
        first_frame=int(header["first_frame"]) + 1,
        filled=filled,
        std_m=std_m,
    )


def _string(group: dict[str, Any], name: str) -> str:
    if name not in group:
        return ""
    value = group[name]["value"]
    return str(value[0]) if len(value) else ""


def _labels(group: dict[str, Any], markers: int) -> tuple[str, ...]:
    raw: list[str] = []
    name, k = "LABELS", 1
    while name in group and len(raw) < markers:
        raw.extend(str(label) for label in group[name]["value"])
        k += 1
        name = f"LABELS{k}"
    raw = raw[:markers] + [""] * (markers - len(raw))
    return unique_labels(raw)


def _repair_info(
    parameters: dict[str, Any], markers: int, frames: int, first_frame: int
) -> tuple[np.ndarray | None, FloatArray | None]:
    if GROUP not in parameters:
        return None, None
    group = parameters[GROUP]
    filled_runs = _runs(group, "FILLED", markers, frames, first_frame)
    filled = mask_of(filled_runs, frames, markers) if filled_runs is not None else None
    std_runs = _runs(group, "STD_RUNS", markers, frames, first_frame)
    if std_runs is None:
        return filled, None
    values = np.concatenate(
        [np.ravel(v, order="F") for v in _chunks(group, "STD_MM")] or [np.zeros(0)]
    )
    count = sum(run.length for run in std_runs)
    if values.size < count:
        raise FormatError("MOCAP_PF", f"STD_MM has {values.size} values for {count} samples")
    std_mm = np.full((frames, markers), np.nan)
    offset = 0
    for run in std_runs:
        rows = slice(run.start, run.start + run.length)
        std_mm[rows, run.marker] = values[offset : offset + run.length]
        offset += run.length
    return filled, std_mm / 1000.0


def _chunks(group: dict[str, Any], name: str) -> Iterator[np.ndarray]:
    key, k = name, 1
    while key in group:
        yield np.asarray(group[key]["value"], dtype=float)
        k += 1
        key = f"{name}{k}"


def _runs(
    group: dict[str, Any], name: str, markers: int, frames: int, first_frame: int
) -> list[Gap] | None:
    parts = [c.reshape(3, -1) if c.size % 3 == 0 else None for c in _chunks(group, name)]
    if not parts:
        return None
    if any(p is None for p in parts):
        raise FormatError("MOCAP_PF", f"{name} is not a (3, runs) table")
    table = np.concatenate([p for p in parts if p is not None], axis=1).astype(int)
    runs = [Gap(int(m) - 1, int(s) - first_frame, int(n)) for m, s, n in table.T]
    for run in runs:
        if not (
            0 <= run.marker < markers
            and run.start >= 0
            and run.length >= 1
            and run.start + run.length <= frames
        ):
            raise FormatError("MOCAP_PF", f"{name} run {run} is outside the recording")
    return runs


def _write_path(recording: MarkerRecording, path: Path) -> None:
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [recording.rate_hz]
    point["LABELS"]["value"] = list(recording.labels)
    point["UNITS"]["value"] = ["mm"]
    missing = recording.missing
    filled = recording.filled if recording.filled is not None else np.zeros_like(missing)
    data = np.zeros((4, recording.markers, recording.frames))
    data[:3] = np.where(missing[..., None], 0.0, recording.positions_m * 1000.0).transpose(2, 1, 0)
    data[3] = 1.0
    # The C3D fourth word: low byte the residual / |SCALE|, high byte the camera mask, negative
    # = invalid. ezc3d (<= 1.7) swaps the two bytes (pyomeca/ezc3d#386), so the standard
    # residual byte is set through ezc3d's camera mask: bit 0 gives residual 1 x |SCALE|.
    c3d["data"]["points"] = data
    c3d["data"]["meta_points"]["residuals"] = np.where(missing, -1.0, 0.0).T[None]
    cameras = np.zeros((7, recording.markers, recording.frames), dtype=bool)
    cameras[0] = (~missing & ~filled).T
    c3d["data"]["meta_points"]["camera_masks"] = cameras
    c3d["header"]["points"]["first_frame"] = recording.first_frame - 1  # ezc3d counts from 0
    filled_runs = runs_of(recording.filled) if recording.filled is not None else []
    has_std = np.isfinite(recording.std_m) if recording.std_m is not None else None
    std_runs = runs_of(has_std) if has_std is not None else []
    stds = int(has_std.sum()) if has_std is not None else 0
    needed = 3 * (len(filled_runs) + len(std_runs)) + stds
    if needed > MAX_REPAIR_VALUES:
        raise ValueError(
            f"the repair ({len(filled_runs)} filled runs, {len(std_runs)} runs with a std) needs "
            f"{needed} values, more than a C3D parameter section holds ({MAX_REPAIR_VALUES}): "
            "write CSV (filled and std_mm columns) for this recording"
        )
    if recording.filled is not None:
        _add_runs(
            c3d,
            "FILLED",
            filled_runs,
            recording.first_frame,
            "filled runs: marker (1..), first frame, frames",
        )
    if recording.std_m is not None:
        runs = std_runs
        _add_runs(
            c3d,
            "STD_RUNS",
            runs,
            recording.first_frame,
            "runs with a posterior std: marker (1..), first frame, frames",
        )
        values = (
            np.concatenate(
                [recording.std_m[r.start : r.start + r.length, r.marker] for r in runs]
                or [np.zeros(0)]
            )
            * 1000.0
        )
        _add_values(c3d, "STD_MM", values, "posterior std (mm) of STD_RUNS samples; -1 pads")
    c3d.write(str(path))


def _add_runs(c3d: Any, name: str, runs: list[Gap], first_frame: int, note: str) -> None:
    table = (
        np.array([[r.marker + 1, r.start + first_frame, r.length] for r in runs], dtype=float)
        .reshape(-1, 3)
        .T
    )
    for k, start in enumerate(range(0, max(table.shape[1], 1), RUNS_PER_PARAMETER)):
        chunk = table[:, start : start + RUNS_PER_PARAMETER]
        key = name if k == 0 else f"{name}{k + 1}"
        c3d.add_parameter(GROUP, key, chunk if chunk.size else np.zeros((3, 0)), note)


def _add_values(c3d: Any, name: str, values: FloatArray, note: str) -> None:
    per = STD_ROWS * STD_COLUMNS
    for k, start in enumerate(range(0, max(values.size, 1), per)):
        chunk = values[start : start + per]
        key = name if k == 0 else f"{name}{k + 1}"
        if chunk.size > STD_ROWS:
            columns = -(-chunk.size // STD_ROWS)
            padded = np.full(STD_ROWS * columns, -1.0)
            padded[: chunk.size] = chunk
            chunk = padded.reshape(STD_ROWS, columns, order="F")
        c3d.add_parameter(GROUP, key, chunk, note)


@contextlib.contextmanager
def _temporary_file(content: bytes | None) -> Iterator[Path]:
    handle, name = tempfile.mkstemp(suffix=".c3d")
    try:
        with os.fdopen(handle, "wb") as out:
            if content is not None:
                out.write(content)
        yield Path(name)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name)
