"""Figure -> bytes."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")  # no display, thread-safe rendering to buffers

from matplotlib.figure import Figure

FORMATS = {"png": "image/png", "svg": "image/svg+xml"}
DPI = 120


def render(figure: Figure, fmt: str) -> bytes:
    """PNG or SVG bytes of ``figure`` (raises ValueError for another format)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {sorted(FORMATS)}, got {fmt!r}")
    buffer = io.BytesIO()
    figure.savefig(buffer, format=fmt, dpi=DPI, bbox_inches="tight")
    return buffer.getvalue()
