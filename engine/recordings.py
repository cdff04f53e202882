"""Real marker recordings: the long CSV format ``frame,time_s,marker,x_mm,y_mm,z_mm,visible``.

A recording becomes the truth of a scene by projecting its 3D markers on a plane; samples the
capture system itself missed stay NaN (no measurement is simulated there, no error computed).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engine.geometry import FloatArray

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class MarkerRecording:
    """``positions_mm`` ``(T, M, 3)`` (NaN where not captured), ``time_s`` ``(T,)``."""

    marker_names: list[str]
    time_s: FloatArray
    positions_mm: FloatArray

    @property
    def missing_fraction(self) -> float:
        """Share of (frame, marker) samples the capture system missed."""
        return float(np.isnan(self.positions_mm[..., 0]).mean())


def load_marker_csv(path: str | Path) -> MarkerRecording:
    """Read a long-format marker CSV; markers keep their order of first appearance."""
    frames: dict[int, float] = {}
    names: dict[str, int] = {}
    samples: list[tuple[int, int, tuple[float, float, float]]] = []
    with Path(path).open(newline="") as handle:
        for row in csv.DictReader(handle):
            frame = int(row["frame"])
            frames[frame] = float(row["time_s"])
            marker = names.setdefault(row["marker"], len(names))
            visible = row.get("visible", "1") == "1" and row["x_mm"] != ""
            xyz = (
                (float(row["x_mm"]), float(row["y_mm"]), float(row["z_mm"]))
                if visible
                else (np.nan, np.nan, np.nan)
            )
            samples.append((frame, marker, xyz))
    order = sorted(frames)
    index = {frame: k for k, frame in enumerate(order)}
    positions = np.full((len(order), len(names), 3), np.nan)
    for frame, marker, xyz in samples:
        positions[index[frame], marker] = xyz
    return MarkerRecording(
        marker_names=list(names),
        time_s=np.array([frames[f] for f in order]),
        positions_mm=positions,
    )


def planar_truth_m(recording: MarkerRecording, plane: tuple[str, str] = ("y", "z")) -> FloatArray:
    """Project on a coordinate plane (default: the sagittal y-z plane of a gait): (T, M, 2) m."""
    columns = [AXES[a] for a in plane]
    return recording.positions_mm[..., columns] / 1000.0


def explicit_motion(truth_m: FloatArray) -> dict[str, Any]:
    """The scene ``motion`` JSON uploading ``truth_m`` ``(T, M, 2)`` (null where NaN)."""
    values = truth_m.astype(object)
    values[np.isnan(truth_m)] = None
    return {"kind": "explicit", "positions_m": values.tolist()}
