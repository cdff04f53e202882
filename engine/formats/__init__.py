"""Real captures in and out: marker files (C3D, TRC, long CSV) and camera calibrations.

``read_markers(path_or_bytes, format=None)`` -> ``MarkerRecording`` (positions in metres, NaN
where not measured); the format comes from ``format``, else the file's suffix, else its content
(C3D: byte 2 is 0x50; TRC: it starts with ``PathFileType``; CSV: a ``frame,`` header).
``write_markers(recording, path, format=None)`` and ``markers_bytes(recording, format)`` write
one. A file that cannot be read raises ``FormatError`` naming the file and what is wrong.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from engine.formats.c3d import c3d_bytes, is_c3d, read_c3d, write_c3d
from engine.formats.csv import csv_bytes, read_csv
from engine.formats.recording import FormatError, Gap, MarkerRecording
from engine.formats.trc import read_trc, trc_bytes

MarkerFormat = Literal["c3d", "trc", "csv"]
FORMATS: tuple[MarkerFormat, ...] = ("c3d", "trc", "csv")

__all__ = [
    "FORMATS",
    "FormatError",
    "Gap",
    "MarkerFormat",
    "MarkerRecording",
    "detect_format",
    "markers_bytes",
    "read_markers",
    "write_markers",
]


def detect_format(source: str | Path | bytes, format: str | None = None) -> MarkerFormat:
    """The marker format of ``source``: ``format`` if given, else a path's suffix, else the
    content's first bytes."""
    name = "<bytes>" if isinstance(source, bytes) else str(source)
    if format is not None:
        return _known(format.lower().lstrip("."), name)
    if not isinstance(source, bytes):
        suffix = Path(source).suffix.lower().lstrip(".")
        if suffix in FORMATS:
            return _known(suffix, name)
        try:
            with Path(source).open("rb") as handle:
                head = handle.read(512)
        except OSError as error:
            raise FormatError(name, f"cannot read the file ({error.strerror})") from None
    else:
        head = source[:512]
    if is_c3d(head):
        return "c3d"
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    if text.startswith(b"PathFileType"):
        return "trc"
    if text.startswith(b"frame,"):
        return "csv"
    raise FormatError(name, "not a C3D, TRC or marker CSV file (unrecognised content)")


def read_markers(source: str | Path | bytes, format: str | None = None) -> MarkerRecording:
    """Read a marker file (a path or its bytes) in any of ``FORMATS``."""
    kind = detect_format(source, format)
    if kind == "c3d":
        return read_c3d(source)
    return read_trc(source) if kind == "trc" else read_csv(source)


def write_markers(recording: MarkerRecording, path: str | Path, format: str | None = None) -> None:
    """Write ``recording`` to ``path`` as ``format`` (default: the path's suffix)."""
    kind = _known((format or Path(path).suffix).lower().lstrip("."), str(path))
    if kind == "c3d":
        write_c3d(recording, path)
    else:
        Path(path).write_bytes(markers_bytes(recording, kind))


def markers_bytes(recording: MarkerRecording, format: str) -> bytes:
    """The file of ``recording`` in ``format`` as bytes (what a download sends)."""
    kind = _known(format.lower().lstrip("."), "<bytes>")
    if kind == "c3d":
        return c3d_bytes(recording)
    return trc_bytes(recording) if kind == "trc" else csv_bytes(recording)


def _known(format: str, name: str) -> MarkerFormat:
    for known in FORMATS:
        if format == known:
            return known
    raise FormatError(name, f"unknown marker format {format!r} (one of {', '.join(FORMATS)})")
