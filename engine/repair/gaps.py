"""Gaps of a capture and the donors that can fill them.

A *gap* is a run of frames ``[start, stop)`` where marker ``m`` has no sample. A fill from
other markers (pattern, rigid, PCA, the smoother) needs *donors*: markers visible in every frame
it fills, and *training frames*: frames where the marker and all its donors are visible (the
data that relates them). ``donor_segments`` cuts a gap into segments, each with the donors
visible throughout it (a long real gap sees its neighbours come and go); frames where no other
marker is visible form segments without donors (only the marker's own motion can speak there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from engine.geometry import BoolArray, FloatArray

IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Gap:
    """Frames ``[start, stop)`` of marker ``marker`` without a sample; ``before`` / ``after``:
    whether a sample precedes / follows it (False at the capture's ends)."""

    marker: int
    start: int
    stop: int
    before: bool
    after: bool

    @property
    def frames(self) -> IntArray:
        return np.arange(self.start, self.stop)


@dataclass(frozen=True)
class Segment:
    """Frames ``[start, stop)`` of a gap, filled from ``donors`` (marker indices, maybe
    empty) visible in all of them."""

    start: int
    stop: int
    donors: IntArray


def visible(positions_m: FloatArray) -> BoolArray:
    """``(T, M)``: the samples with three finite coordinates."""
    out: BoolArray = np.asarray(np.isfinite(positions_m).all(axis=-1))
    return out


def runs(mask: BoolArray) -> list[tuple[int, int]]:
    """The maximal runs ``[start, stop)`` of True in a 1-D mask."""
    padded = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def find_gaps(seen: BoolArray, targets: BoolArray | None = None) -> list[Gap]:
    """Every gap of every marker that has at least one sample (``seen (T, M)``), or only those
    holding a ``targets`` sample."""
    frames, markers = seen.shape
    out = []
    for m in range(markers):
        if not seen[:, m].any():
            continue
        for start, stop in runs(~seen[:, m]):
            if targets is not None and not targets[start:stop, m].any():
                continue
            out.append(Gap(m, start, stop, before=start > 0, after=stop < frames))
    return out


def donor_segments(seen: BoolArray, gap: Gap) -> list[Segment]:
    """Cut ``gap`` into segments with a fixed donor set (module docstring): a segment starts
    with the markers visible in its first frame and grows while at least half of them (and at
    least one) stay visible; its donors are those visible throughout. A frame with no other
    marker visible is a segment without donors (consecutive ones merged)."""
    others = seen.copy()
    others[:, gap.marker] = False
    out: list[Segment] = []
    t = gap.start
    while t < gap.stop:
        current = others[t]
        if not current.any():
            u = t + 1
            while u < gap.stop and not others[u].any():
                u += 1
            out.append(Segment(t, u, np.zeros(0, dtype=int)))
            t = u
            continue
        need = max(1, int(np.ceil(current.sum() / 2)))
        u = t + 1
        while u < gap.stop:
            nxt = current & others[u]
            if nxt.sum() < need:
                break
            current = nxt
            u += 1
        out.append(Segment(t, u, np.flatnonzero(current)))
        t = u
    return out


def training_frames(
    seen: BoolArray, marker: int, donors: IntArray, minimum: int = 10
) -> tuple[IntArray, BoolArray]:
    """The donors to keep and the training frames ``(T,)`` mask where ``marker`` and all kept
    donors are visible: donors seen with ``marker`` least often are dropped until at least
    ``minimum`` frames remain (maybe all of them)."""
    donors = np.asarray(donors, dtype=int)
    base = seen[:, marker]
    together = (seen[:, donors] & base[:, None]).sum(axis=0)
    order = donors[np.argsort(-together, kind="stable")]
    while order.size:
        mask = base & seen[:, order].all(axis=1)
        if mask.sum() >= minimum:
            return order, mask
        order = order[:-1]
    return order, base.copy()


def distance_spread_m(positions_m: FloatArray, marker: int, others: IntArray) -> FloatArray:
    """Std over the frames where both are visible of the distance from ``marker`` to each of
    ``others`` (inf for a pair never seen together): how rigidly they move together."""
    d = np.linalg.norm(positions_m[:, others] - positions_m[:, marker : marker + 1], axis=-1)
    count = np.isfinite(d).sum(axis=0)
    spread = np.full(len(others), np.inf)
    ok = count >= 2
    spread[ok] = np.nanstd(d[:, ok], axis=0)
    return spread
