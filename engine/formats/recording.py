"""A marker capture in memory, whatever file it came from: ``MarkerRecording``.

``positions_m`` ``(T, M, 3)`` in metres, NaN where the capture system measured nothing (the
only "not observed"); a sample is either fully measured (three finite coordinates) or fully
NaN. A repaired recording also carries ``filled`` ``(T, M)`` (the sample was computed, not
measured) and ``std_m`` ``(T, M)`` (the posterior standard deviation of a computed sample, per
axis: ``x_true - x ~ N(0, std^2 I_3)``; NaN where none is given). Frame ``t`` (row ``t``) is the
file's frame number ``first_frame + t`` and lies at ``t / rate_hz`` seconds from the first one.

Construction validates shapes, labels and rate and raises ``engine.errors.SpecError`` naming the
field; readers turn that, and any corrupt content, into a ``FormatError`` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from engine.errors import SpecError
from engine.geometry import FloatArray

BoolArray = npt.NDArray[np.bool_]


class FormatError(ValueError):
    """A marker or calibration file could not be read: ``source`` (the path, or ``<bytes>``)
    and ``message`` (what is wrong with it)."""

    def __init__(self, source: str | Path, message: str) -> None:
        super().__init__(f"{source}: {message}")
        self.source = str(source)
        self.message = message


@dataclass(frozen=True)
class Gap:
    """A run of missing samples of marker ``marker`` (index into ``labels``): rows
    ``start .. start + length - 1`` of ``positions_m``."""

    marker: int
    start: int
    length: int


@dataclass(frozen=True)
class MarkerRecording:
    """Labelled 3D marker trajectories at a constant rate (see the module docstring)."""

    labels: tuple[str, ...]
    rate_hz: float
    positions_m: FloatArray
    first_frame: int = 1
    filled: BoolArray | None = field(default=None)
    std_m: FloatArray | None = field(default=None)

    def __post_init__(self) -> None:
        labels = tuple(self.labels)
        if not all(isinstance(label, str) and label for label in labels):
            raise SpecError("labels", "every label must be a non-empty string")
        if len(set(labels)) != len(labels):
            twice = sorted({label for label in labels if labels.count(label) > 1})
            raise SpecError("labels", f"labels must be unique; repeated: {', '.join(twice)}")
        object.__setattr__(self, "labels", labels)
        rate = float(self.rate_hz)
        if not np.isfinite(rate) or rate <= 0:
            raise SpecError("rate_hz", f"must be a finite positive rate, got {self.rate_hz!r}")
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "first_frame", int(self.first_frame))
        positions = np.asarray(self.positions_m, dtype=float)
        if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[1] != len(labels):
            raise SpecError(
                "positions_m",
                f"must be (frames, {len(labels)} markers, 3), got shape {positions.shape}",
            )
        if np.isinf(positions).any():
            raise SpecError("positions_m", "infinite coordinate (NaN is the only 'not measured')")
        nan = np.isnan(positions)
        if (nan.any(axis=2) != nan.all(axis=2)).any():
            raise SpecError("positions_m", "a sample has some NaN coordinates but not all three")
        object.__setattr__(self, "positions_m", positions)
        missing = nan[..., 0]
        if self.filled is not None:
            filled = np.asarray(self.filled)
            if filled.shape != missing.shape or filled.dtype != np.bool_:
                raise SpecError("filled", f"must be a bool (frames, markers) {missing.shape} array")
            if (filled & missing).any():
                raise SpecError("filled", "a filled sample must have a position")
            object.__setattr__(self, "filled", filled)
        if self.std_m is not None:
            std = np.asarray(self.std_m, dtype=float)
            if std.shape != missing.shape:
                raise SpecError("std_m", f"must be (frames, markers) {missing.shape}")
            if np.isinf(std).any() or (std < 0).any():
                raise SpecError("std_m", "must be >= 0 and finite, or NaN where not given")
            if (np.isfinite(std) & missing).any():
                raise SpecError("std_m", "a std is given for a sample without a position")
            object.__setattr__(self, "std_m", std)

    @property
    def frames(self) -> int:
        """T, the number of frames."""
        return int(self.positions_m.shape[0])

    @property
    def markers(self) -> int:
        """M, the number of markers."""
        return int(self.positions_m.shape[1])

    @property
    def time_s(self) -> FloatArray:
        """``(T,)`` time of each frame from the first one, ``t / rate_hz``."""
        return np.arange(self.frames) / self.rate_hz

    @property
    def missing(self) -> BoolArray:
        """``(T, M)`` True where no position is known."""
        return np.isnan(self.positions_m[..., 0])

    @property
    def missing_fraction(self) -> FloatArray:
        """``(M,)`` share of each marker's frames without a position."""
        if self.frames == 0:
            return np.zeros(self.markers)
        return self.missing.mean(axis=0)

    def gaps(self) -> list[Gap]:
        """Every run of missing samples, by marker then start."""
        return runs_of(self.missing)


def runs_of(mask: BoolArray) -> list[Gap]:
    """The maximal runs of True along axis 0 of a ``(T, M)`` mask, by marker then start."""
    mask = np.asarray(mask, dtype=bool)
    frames, markers = mask.shape
    padded = np.zeros((frames + 2, markers), dtype=np.int8)
    padded[1:-1] = mask
    change = np.diff(padded, axis=0)
    gaps: list[Gap] = []
    for m in range(markers):
        starts = np.flatnonzero(change[:, m] == 1)
        ends = np.flatnonzero(change[:, m] == -1)
        gaps.extend(Gap(m, int(s), int(e - s)) for s, e in zip(starts, ends, strict=True))
    return gaps


def mask_of(gaps: list[Gap], frames: int, markers: int) -> BoolArray:
    """The ``(T, M)`` mask that is True on ``gaps`` (the inverse of ``runs_of``)."""
    mask = np.zeros((frames, markers), dtype=bool)
    for gap in gaps:
        mask[gap.start : gap.start + gap.length, gap.marker] = True
    return mask


def unique_labels(raw: list[str]) -> tuple[str, ...]:
    """File labels made usable: stripped, a blank one named ``M<index+1>``, a repeated one
    suffixed ``_2``, ``_3``... (files in the wild have both)."""
    out: list[str] = []
    taken: set[str] = set()
    for index, label in enumerate(raw):
        name = label.strip() or f"M{index + 1}"
        candidate, k = name, 1
        while candidate in taken:
            k += 1
            candidate = f"{name}_{k}"
        taken.add(candidate)
        out.append(candidate)
    return tuple(out)


MAX_FRAME_SPAN_FACTOR = 4
"""A text file's frame numbers may span at most this many times its frames (+ 100): frames
absent from it become rows of NaN, and frame numbers 1 and 10^9 must not allocate 10^9 rows."""


def check_frame_span(source: str | Path, first: int, last: int, count: int) -> None:
    """Refuse frame numbers that jump far beyond the frames a file has."""
    if last - first + 1 > MAX_FRAME_SPAN_FACTOR * count + 100:
        raise FormatError(
            source, f"frame numbers {first}..{last} span far more than its {count} frames"
        )


def build(source: str | Path, **fields: object) -> MarkerRecording:
    """``MarkerRecording(**fields)``, its validation errors reported as a ``FormatError``."""
    try:
        return MarkerRecording(**fields)  # type: ignore[arg-type]
    except SpecError as error:
        raise FormatError(source, f"{error.field}: {error.message}") from None
