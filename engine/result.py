"""The result of a run: its typed summary (``engine.summary.RunSummary``) and named arrays,
with the API's field names."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from engine.geometry import FloatArray
from engine.summary import RunSummary

ARRAY_AXES: dict[str, str] = {
    "truth_m": "(T, M, 2) true positions, NaN where unknown",
    "estimates_m": "(T, M, 2) posterior means",
    "covariances_m2": "(T, M, 2, 2) posterior covariances",
    "errors_mm": "(T, M) Euclidean error, NaN where the truth is unknown",
    "bearings_rad": "(T, M, C) measured bearings, NaN = not observed",
    "visible": "(T, M, C) camera c measured marker m",
    "occluded": "(T, M, C) the sight line crosses an obstacle",
    "cameras_not_seeing": "(T, M) occlusion chronogram",
    "observable": "(T, M) two cameras that see the marker have lines of sight crossing at "
    "min_crossing_angle_deg or more (geometry from the truth where known, else the estimates)",
    "ess": "(T, M) effective sample size; NaN (null) in every frame for a method that ran no "
    "particle cloud (the summary's mean_ess null: a Kalman filter, a triangulation, the 3D "
    "rigid filter): it has none",
    "resampled": "(T, M) the marker's filter resampled",
    "degenerate": "(T, M) degenerate update (likelihood underflow or singular innovation)",
    "inconsistent": "(T,) the filter failed its consistency test (engine.consistency: the NIS "
    "of the frame's bearings against the prediction, chi-square tail < alpha)",
    "pcrb_rmse_mm": "(T, M) posterior Cramer-Rao bound on the RMS position error (filtering), "
    "under the filter's per-marker motion model; a strict bound only when the truth follows "
    "that model (summary.pcrb.strict_bound), otherwise a reference curve; NaN without truth",
    "pcrb_smoothed_rmse_mm": "(T, M) the same bound for smoothing (all frames' bearings)",
    "smoothed_estimates_m": "(T, M, 2) smoothed posterior means (with a smoother)",
    "smoothed_covariances_m2": "(T, M, 2, 2) smoothed posterior covariances (with a smoother)",
    "smoothed_errors_mm": "(T, M) Euclidean error of the smoothed estimates",
    "posterior_mass": "(R, T, M) posterior probability within radii_mm[r] of the truth",
    "cloud_frames": "(F,) frames of the particle-cloud samples",
    "cloud_m": "(F, S, M, 2) particle-cloud samples",
}


@dataclass(frozen=True)
class RunResult:
    """``run_summary`` is the typed summary (no NaN: unknown numbers are None), ``summary`` its
    JSON (the field names users see); ``arrays`` per ARRAY_AXES."""

    run_summary: RunSummary
    arrays: dict[str, np.ndarray] = field(repr=False)

    @cached_property
    def summary(self) -> dict[str, Any]:
        """The summary's JSON: ``RunSummary.to_json()`` (flat ``p_within_{r}mm``, nested
        ``smoothed``)."""
        return self.run_summary.to_json()

    def to_json(self, include_arrays: bool = True) -> dict[str, Any]:
        """The summary, plus every array as nested lists (NaN -> None) when asked."""
        out = dict(self.summary)
        if include_arrays:
            out["arrays"] = {name: to_jsonable(value) for name, value in self.arrays.items()}
        return out


def ran_particles(summary: RunSummary) -> bool:
    """Whether the run had a particle cloud, hence an effective sample size: some marker has a
    ``mean_ess`` (null for every marker of a Kalman filter, a triangulation, the 3D rigid
    filter)."""
    return any(marker.mean_ess is not None for marker in summary.markers)


def finite_or_none(value: float) -> float | None:
    """A float for JSON: NaN and infinities become None."""
    return None if not math.isfinite(value) else float(value)


def to_jsonable(array: np.ndarray | FloatArray) -> Any:
    """Nested lists with None for NaN (JSON has no NaN)."""
    if array.dtype.kind == "f":
        values = array.astype(object)
        values[np.isnan(array)] = None
        return values.tolist()
    return array.tolist()
