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

ezc3d loops or crashes on some corrupt files, so the header and the parameter records are
checked here first and ezc3d's parse runs in a forked child process (``_isolated_extract``):
whatever the file, reading it gives a recording or a ``FormatError``.

The parameter section holds at most 255 blocks of 512 bytes (130 KB), so the group is kept under
``MAX_REPAIR_VALUES`` floats (3 per run plus one per std: e.g. 20,000 filled samples in 1,500
gaps); a larger repair is refused with a message pointing to the CSV format.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import select
import shutil
import signal
import struct
import tempfile
import time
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

READ_TIMEOUT_S = 10.0
"""ezc3d's parse of a file may take this long (plus 1 s per MB) before it is called a loop."""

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
    if not str(target).endswith(".c3d"):
        # ezc3d appends ".c3d" to any other name (".C3D" too): write elsewhere and move.
        with _temporary_file(None) as temporary:
            _write_path(recording, temporary)
            shutil.move(temporary, target)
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


def check_parameters(data: bytes, source: str | Path) -> None:
    """Walk the parameter section's records (C3D manual, "the parameter section") and refuse
    one that leaves the section, overlaps the next, or has an unknown type, before ezc3d reads
    it (ezc3d crashes or loops on such records). Each record: name length (int8, negative =
    locked; 0 ends), group id (int8: negative a group, positive a parameter of that group),
    the name, int16 offset to the next record (0: last), then a group's description, or a
    parameter's type (-1 char, 1 byte, 2 int16, 4 float), dimensions and data, description."""
    start = (data[0] - 1) * 512
    end = min(len(data), start + data[start + 2] * 512)
    order = PROCESSORS[data[start + 3]]
    position = start + 4
    groups: set[int] = set()
    members: set[int] = set()
    while position + 2 <= end:
        length, group = struct.unpack("bb", data[position : position + 2])
        if length == 0:
            break
        name = data[position + 2 : position + 2 + abs(length)].decode("latin-1")
        link = position + 2 + abs(length)
        if group == 0 or link + 3 > end or not all(c >= " " for c in name):
            raise FormatError(source, f"corrupt parameter section at byte {position}")
        (offset,) = struct.unpack(order + "h", data[link : link + 2])
        if group < 0:
            groups.add(-group)
            content_end = link + 3 + data[link + 2]
        else:
            members.add(group)
            kind = struct.unpack("b", data[link + 2 : link + 3])[0]
            ndims = data[link + 3] if link + 3 < end else 255
            if kind not in (-1, 1, 2, 4) or ndims > 7 or link + 4 + ndims > end:
                raise FormatError(source, f"corrupt parameter {name!r} (byte {position})")
            dims = data[link + 4 : link + 4 + ndims]
            size = abs(kind) * int(np.prod([int(d) for d in dims])) if ndims else abs(kind)
            described = link + 4 + ndims + size
            if described >= end:
                raise FormatError(source, f"parameter {name!r} runs past its section")
            content_end = described + 1 + data[described]
        if content_end > end:
            raise FormatError(source, f"parameter record at byte {position} runs past its section")
        if offset == 0:
            break
        following = link + offset
        if offset < 0 or following < content_end or following > end:
            raise FormatError(source, f"corrupt parameter section: a bad link at byte {link}")
        position = following
    if members - groups:
        raise FormatError(source, f"parameters of undefined groups {sorted(members - groups)}")


def _read_path(path: Path, source: str | Path, data: bytes) -> MarkerRecording:
    check_structure(data, source)
    check_parameters(data, source)
    meta, arrays = _isolated_extract(path, source, len(data))
    points = arrays["points"]  # (3, M, T)
    markers, frames = points.shape[1], points.shape[2]
    expected = meta["last_frame"] - meta["first_frame"] + 1
    if markers > 0 and frames < expected:
        raise FormatError(source, f"truncated: {frames} of its {expected} frames are in the file")
    rate = meta["rate"] if meta["rate"] is not None and meta["rate"] > 0 else meta["frame_rate"]
    units = meta["units"].strip().lower()
    if units not in UNIT_M:
        raise FormatError(source, f"POINT:UNITS {units!r} is not one of mm, cm, m")
    raw = meta["labels"][:markers]
    labels = unique_labels(raw + [""] * (markers - len(raw)))
    residuals = arrays["residuals"]  # (M, T)
    xyz = points.transpose(2, 1, 0) * UNIT_M[units]  # (T, M, 3)
    invalid = (residuals.T < 0) | np.all(points == 0, axis=0).T | ~np.isfinite(points).all(axis=0).T
    xyz[invalid] = np.nan
    first_frame = meta["first_frame"] + 1  # ezc3d counts from 0, the file from 1
    group = {k.split(":", 1)[1]: v for k, v in arrays.items() if k.startswith(GROUP + ":")}
    try:
        filled, std_m = _repair_info(
            group if meta["has_group"] else None, markers, frames, first_frame
        )
    except FormatError as error:
        raise FormatError(source, f"{GROUP} group: {error.message}") from None
    if filled is not None:
        filled &= ~invalid
    if std_m is not None:
        std_m[invalid] = np.nan
    return build(
        source,
        labels=labels,
        rate_hz=rate,
        positions_m=xyz,
        first_frame=first_frame,
        filled=filled,
        std_m=std_m,
    )


def _extract(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """What the reader needs from ezc3d's parse: header frames and rate, ``POINT`` labels,
    rate and units, the points (3, M, T), residuals (M, T) and the ``MOCAP_PF`` values."""
    c3d = ezc3d.c3d(str(path))
    header = c3d["header"]["points"]
    point = c3d["parameters"]["POINT"]
    labels: list[str] = []
    name, k = "LABELS", 1
    while name in point:
        labels.extend(str(label) for label in point[name]["value"])
        k += 1
        name = f"LABELS{k}"
    rate = np.ravel(point["RATE"]["value"]) if "RATE" in point else np.zeros(0)
    units = point["UNITS"]["value"] if "UNITS" in point else []
    points = np.asarray(c3d["data"]["points"], dtype=float)
    if points.ndim != 3 or points.shape[0] < 3:
        raise ValueError("no 3D point data")
    meta = {
        "first_frame": int(header["first_frame"]),
        "last_frame": int(header["last_frame"]),
        "frame_rate": float(header["frame_rate"]),
        "rate": float(rate[0]) if rate.size else None,
        "units": str(units[0]) if len(units) else "",
        "labels": labels,
        "has_group": GROUP in c3d["parameters"],
    }
    arrays = {
        "points": np.ascontiguousarray(points[:3]),
        "residuals": np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)[0],
    }
    if meta["has_group"]:
        for key, parameter in c3d["parameters"][GROUP].items():
            if key != "__METADATA__":
                arrays[f"{GROUP}:{key}"] = np.asarray(parameter["value"], dtype=float)
    return meta, arrays


def _isolated_extract(
    path: Path, source: str | Path, size: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``_extract`` in a forked child process: ezc3d crashes (segmentation fault) or loops on
    some corrupt parameter values (a missing ANALOG:SCALE, short FORCE_PLATFORM tables...) that
    no check here can foresee, and neither may take the reading process down. The child sends
    JSON + an ``.npz`` (no pickle) through a pipe; a crash, a loop past ``READ_TIMEOUT_S``
    (+ 1 s per MB) or an ezc3d exception is a ``FormatError``."""
    if not hasattr(os, "fork"):
        try:
            return _extract(path)
        except Exception as error:
            raise FormatError(source, f"corrupt C3D file ({error})") from None
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: parse, send, leave without running any of the parent's cleanup
        status = 1
        try:
            os.close(read_end)
            try:
                meta, arrays = _extract(path)
                buffer = io.BytesIO()
                np.savez(buffer, allow_pickle=False, **arrays)
                head = json.dumps(meta).encode()
                payload = len(head).to_bytes(8, "little") + head + buffer.getvalue()
                status = 0
            except Exception as error:
                payload = str(error).encode(errors="replace")
            with os.fdopen(write_end, "wb") as out:
                out.write(payload)
        finally:
            os._exit(status)
    os.close(write_end)
    chunks: list[bytes] = []
    deadline = time.monotonic() + READ_TIMEOUT_S + size / 1e6
    with os.fdopen(read_end, "rb", buffering=0) as pipe:
        while True:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([pipe], [], [], max(left, 0.0))
            if not ready:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                raise FormatError(source, "corrupt C3D file: ezc3d did not finish reading it")
            chunk = pipe.read(1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    payload = b"".join(chunks)
    if os.WIFSIGNALED(status):
        raise FormatError(
            source, f"corrupt C3D file: ezc3d crashed reading it (signal {os.WTERMSIG(status)})"
        )
    if os.WEXITSTATUS(status) != 0:
        raise FormatError(source, f"corrupt C3D file ({payload.decode(errors='replace')})")
    length = int.from_bytes(payload[:8], "little")
    meta = json.loads(payload[8 : 8 + length])
    with np.load(io.BytesIO(payload[8 + length :]), allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    return meta, arrays


def _repair_info(
    group: dict[str, np.ndarray] | None, markers: int, frames: int, first_frame: int
) -> tuple[np.ndarray | None, FloatArray | None]:
    if group is None:
        return None, None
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
        raise FormatError(GROUP, f"STD_MM has {values.size} values for {count} samples")
    std_mm = np.full((frames, markers), np.nan)
    offset = 0
    for run in std_runs:
        rows = slice(run.start, run.start + run.length)
        std_mm[rows, run.marker] = values[offset : offset + run.length]
        offset += run.length
    return filled, std_mm / 1000.0


def _chunks(group: dict[str, np.ndarray], name: str) -> Iterator[np.ndarray]:
    key, k = name, 1
    while key in group:
        yield np.asarray(group[key], dtype=float)
        k += 1
        key = f"{name}{k}"


def _runs(
    group: dict[str, np.ndarray], name: str, markers: int, frames: int, first_frame: int
) -> list[Gap] | None:
    parts = [c.reshape(3, -1) if c.size % 3 == 0 else None for c in _chunks(group, name)]
    if not parts:
        return None
    if any(p is None for p in parts):
        raise FormatError(GROUP, f"{name} is not a (3, runs) table")
    table = np.concatenate([p for p in parts if p is not None], axis=1).astype(int)
    runs = [Gap(int(m) - 1, int(s) - first_frame, int(n)) for m, s, n in table.T]
    for run in runs:
        if not (
            0 <= run.marker < markers
            and run.start >= 0
            and run.length >= 1
            and run.start + run.length <= frames
        ):
            raise FormatError(GROUP, f"{name} run {run} is outside the recording")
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
