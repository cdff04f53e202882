"""The typed result of a gap repair and the options every repair method takes.

A repair method maps a capture ``positions_m (T, M, 3)`` (NaN: not measured) to
``RepairResult``: the repaired positions (measured samples unchanged, bit for bit), the
``filled (T, M)`` mask, the per-sample posterior std ``std_m (T, M)`` (NaN where the method
gives none: every baseline; 0 at a measured sample for the smoother), and, for every sample
that is still missing, why (``still_missing_by_cause``, cause -> (T, M) mask, disjoint):

- ``never_seen``: the marker has no sample in the whole capture (nothing can tell where it is);
- ``out_of_volume``: no marker at all is visible in the frame (the subject left the volume) and
  the method could not fill it from the marker's own motion;
- ``too_uncertain``: the smoother's posterior std is above ``max_fill_std_m`` (a gap too long
  for what the data says);
- ``not_fillable``: the method's own model cannot fill it (a spline outside the marker's first
  and last sample, a gap longer than ``max_gap_frames``, fewer donors than the method needs).

``std_m`` is one number per sample: the per-axis posterior std, root-mean-square over the three
axes, ``sqrt((s_x^2 + s_y^2 + s_z^2) / 3)``; ``std_axes_m (T, M, 3)`` keeps the three.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from engine.geometry import BoolArray, FloatArray

CAUSES = ("never_seen", "out_of_volume", "too_uncertain", "not_fillable")


@dataclass(frozen=True)
class RepairOptions:
    """What a repair method may be told. Lengths in metres, times in frames.

    ``max_fill_std_m``: the smoother leaves a sample missing when its posterior std is above
    this (default 10 mm). ``max_gap_frames``: gaps longer than this are not filled (None: no
    limit). ``pca_sigma_m``: the distance scale of the PCA donor weights
    ``w_j = exp(-d_j^2 / (2 sigma^2))`` (Gloersen & Federolf 2016; 200 mm). ``rigid_donors``:
    how many donors a rigid fill of a marker outside a declared cluster uses (the markers whose
    distance to it varies least). ``targets``: fill only the gaps that hold one of these
    ``(T, M)`` samples (None: every gap); the benchmark cuts one gap at a time with it."""

    max_fill_std_m: float = 0.010
    max_gap_frames: int | None = None
    pca_sigma_m: float = 0.200
    rigid_donors: int = 4
    targets: BoolArray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class RepairResult:
    """A repaired capture (module docstring). ``method``: the registry name; ``models``:
    per marker, which model filled it (for the smoother: 'rigid', 'pca' or 'dynamics', the
    one with the smaller cross-validated error), empty where nothing was filled."""

    method: str
    positions_m: FloatArray
    filled: BoolArray
    std_m: FloatArray
    still_missing_by_cause: Mapping[str, BoolArray]
    std_axes_m: FloatArray | None = None
    models: tuple[str, ...] = ()

    @property
    def still_missing(self) -> BoolArray:
        """``(T, M)``: samples that are NaN after the repair."""
        out: BoolArray = np.asarray(~np.isfinite(self.positions_m).all(axis=-1))
        return out

    def counts(self) -> dict[str, list[int]]:
        """Per marker counts: 'filled' and one entry per cause of a still-missing sample."""
        out = {"filled": self.filled.sum(axis=0).astype(int).tolist()}
        for cause in CAUSES:
            out[cause] = self.still_missing_by_cause[cause].sum(axis=0).astype(int).tolist()
        return out


def missing_causes(
    original_m: FloatArray, repaired_m: FloatArray, uncertain: BoolArray | None = None
) -> dict[str, BoolArray]:
    """Why each sample still NaN in ``repaired_m`` is missing (module docstring): never seen
    first, then out of volume (no marker visible in ``original_m`` that frame), then too
    uncertain (``uncertain``, the smoother's posterior std over its threshold), else not
    fillable. Disjoint masks, ``(T, M)`` each."""
    seen: BoolArray = np.asarray(np.isfinite(original_m).all(axis=-1))
    left: BoolArray = np.asarray(~np.isfinite(repaired_m).all(axis=-1))
    any_frame: BoolArray = np.asarray(seen.any(axis=0))
    any_marker: BoolArray = np.asarray(seen.any(axis=1))
    never = left & ~any_frame[None, :]
    out_of_volume = left & ~never & ~any_marker[:, None]
    rest = left & ~never & ~out_of_volume
    too_uncertain = rest & uncertain if uncertain is not None else np.zeros_like(rest)
    return {
        "never_seen": never,
        "out_of_volume": out_of_volume,
        "too_uncertain": too_uncertain,
        "not_fillable": rest & ~too_uncertain,
    }
