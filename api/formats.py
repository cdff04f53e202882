"""Per-frame series of a result, as JSON (orjson, NaN -> null) or CSV (NaN -> empty)."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


@dataclass(frozen=True)
class SeriesKind:
    """Which stored arrays a series endpoint serves and how it lays them out."""

    arrays: tuple[str, ...]
    per_marker: Callable[[dict[str, np.ndarray], int], dict[str, Any]]
    csv_columns: Callable[[dict[str, np.ndarray]], list[tuple[str, np.ndarray]]]
    optional: tuple[str, ...] = ()
    """Arrays served when the result has them (results stored before they existed lack them)."""


def _column(array: np.ndarray, m: int) -> np.ndarray:
    return np.ascontiguousarray(array[:, m])


def _flat(array: np.ndarray) -> np.ndarray:
    """A (T, M) array frame-major as one column (row order: frame, then marker)."""
    return np.ascontiguousarray(array).reshape(-1)


def _errors_csv(a: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    return [("error_mm", _flat(a["errors_mm"]))]


def _ess_csv(a: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    return [("ess", _flat(a["ess"])), ("resampled", _flat(a["resampled"])),
            ("degenerate", _flat(a["degenerate"]))]


AXES = ("x", "y", "z")


def _trajectories_csv(a: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """``truth_x_m, truth_y_m[, truth_z_m], estimate_x_m, ...``: D columns each (z in 3D)."""
    columns = []
    for name, key in (("truth", "truth_m"), ("estimate", "estimates_m")):
        array = a[key]
        columns += [(f"{name}_{axis}_m", _flat(array[..., d]))
                    for d, axis in enumerate(AXES[: array.shape[-1]])]
    return columns


def _occlusions_csv(a: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    columns = [("cameras_not_seeing", _flat(a["cameras_not_seeing"]))]
    if "observable" in a:
        columns.append(("observable", _flat(a["observable"])))
    visible, occluded = a["visible"], a["occluded"]
    for c in range(visible.shape[2]):
        columns.append((f"camera_{c + 1}_visible", _flat(visible[..., c])))
    for c in range(occluded.shape[2]):
        columns.append((f"camera_{c + 1}_occluded", _flat(occluded[..., c])))
    return columns


SERIES: dict[str, SeriesKind] = {
    "errors": SeriesKind(
        ("errors_mm",),
        lambda a, m: {"errors_mm": _column(a["errors_mm"], m)},
        _errors_csv,
    ),
    "occlusions": SeriesKind(
        ("cameras_not_seeing", "visible", "occluded"),
        lambda a, m: {"cameras_not_seeing": _column(a["cameras_not_seeing"], m),
                      **({"observable": _column(a["observable"], m)} if "observable" in a
                         else {}),
                      "visible": np.ascontiguousarray(a["visible"][:, m, :]),
                      "occluded": np.ascontiguousarray(a["occluded"][:, m, :])},
        _occlusions_csv,
        optional=("observable",),
    ),
    "trajectories": SeriesKind(
        ("truth_m", "estimates_m"),
        lambda a, m: {"truth_m": np.ascontiguousarray(a["truth_m"][:, m, :]),
                      "estimates_m": np.ascontiguousarray(a["estimates_m"][:, m, :])},
        _trajectories_csv,
    ),
    "ess": SeriesKind(
        ("ess", "resampled", "degenerate"),
        lambda a, m: {"ess": _column(a["ess"], m), "resampled": _column(a["resampled"], m),
                      "degenerate": _column(a["degenerate"], m)},
        _ess_csv,
    ),
}


def series_json(kind: str, job_id: int, arrays: dict[str, np.ndarray]) -> bytes:
    """``{job_id, frame_count, marker_count, camera_count?, markers: [{marker, ...}]}``."""
    spec = SERIES[kind]
    first = arrays[spec.arrays[0]]
    frames, markers = int(first.shape[0]), int(first.shape[1])
    body: dict[str, Any] = {"job_id": job_id, "frame_count": frames, "marker_count": markers}
    if "visible" in arrays:
        body["camera_count"] = int(arrays["visible"].shape[2])
    body["markers"] = [{"marker": m + 1, **spec.per_marker(arrays, m)} for m in range(markers)]
    return orjson.dumps(body, option=JSON_OPTIONS)


def _cells(column: np.ndarray) -> list[str]:
    if column.dtype == np.bool_:
        column = column.astype(np.int8)
    text = orjson.dumps(column, option=JSON_OPTIONS).decode()[1:-1]
    return text.replace("null", "").split(",") if text else []


def csv_cell(value: Any) -> str:
    """One CSV cell: empty for no value, text and numbers as they are, anything else
    (lists, objects, booleans) as compact JSON."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, int | float) and not isinstance(value, bool):
        return str(value)
    return orjson.dumps(value, option=JSON_OPTIONS).decode()


def write_csv(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """Every CSV the project writes goes through here: the ``csv`` module quotes cells that
    hold commas, quotes or newlines, so every row has the header's column count."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return out.getvalue()


def series_csv(kind: str, arrays: dict[str, np.ndarray]) -> str:
    """One row per frame and marker: ``frame,marker,<values>``; empty cell = no value."""
    spec = SERIES[kind]
    first = arrays[spec.arrays[0]]
    frames, markers = int(first.shape[0]), int(first.shape[1])
    named = [("frame", np.repeat(np.arange(frames, dtype=np.int32), markers)),
             ("marker", np.tile(np.arange(1, markers + 1, dtype=np.int32), frames)),
             *spec.csv_columns(arrays)]
    rows = zip(*(_cells(column) for _, column in named), strict=True)
    return write_csv([name for name, _ in named], rows)


MEASUREMENTS = ("bearings_rad", "centroids_px")
"""The stored measurement arrays (``Sensor.measurement_name``): ``(T, M, C)`` bearings of a
planar job, ``(T, M, C, 2)`` pixel centroids of a 3D one; NaN = not observed."""


def measurement_name(arrays: dict[str, np.ndarray]) -> str:
    """Which of ``MEASUREMENTS`` a result holds (KeyError when none)."""
    for name in MEASUREMENTS:
        if name in arrays:
            return name
    raise KeyError("no measurements")


def measurements_json(job_id: int, arrays: dict[str, np.ndarray]) -> bytes:
    """``{job_id, frame_count, marker_count, camera_count, measurement, markers: [{marker,
    <measurement>: (T, C) bearings or (T, C, 2) centroids, null = not observed}]}``."""
    name = measurement_name(arrays)
    measured = arrays[name]
    frames, markers, cameras = (int(n) for n in measured.shape[:3])
    body = {"job_id": job_id, "frame_count": frames, "marker_count": markers,
            "camera_count": cameras, "measurement": name,
            "markers": [{"marker": m + 1, name: np.ascontiguousarray(measured[:, m])}
                        for m in range(markers)]}
    return orjson.dumps(body, option=JSON_OPTIONS)


def measurements_csv(arrays: dict[str, np.ndarray]) -> str:
    """One row per frame, marker and camera: ``frame,marker,camera,bearing_rad`` (planar) or
    ``frame,marker,camera,u_px,v_px`` (pinhole); empty cells = not observed."""
    name = measurement_name(arrays)
    measured = arrays[name]
    frames, markers, cameras = (int(n) for n in measured.shape[:3])
    index = np.indices((frames, markers, cameras)).reshape(3, -1)
    named = [("frame", index[0].astype(np.int32)), ("marker", (index[1] + 1).astype(np.int32)),
             ("camera", (index[2] + 1).astype(np.int32))]
    if name == "bearings_rad":
        named.append(("bearing_rad", measured.reshape(-1)))
    else:
        flat = measured.reshape(-1, 2)
        named += [("u_px", np.ascontiguousarray(flat[:, 0])),
                  ("v_px", np.ascontiguousarray(flat[:, 1]))]
    rows = zip(*(_cells(column) for _, column in named), strict=True)
    return write_csv([label for label, _ in named], rows)


def table_csv(rows: list[dict[str, Any]]) -> str:
    """A batch's aggregated table, one row per sweep point, markers as column groups; a swept
    value that is a list or an object is one cell of compact JSON."""
    if not rows:
        return write_csv(["point"], [])
    params = list(rows[0]["params"])
    marker_fields: list[str] = []
    for row in rows:
        for marker in row["markers"]:
            for key in marker:
                if key != "marker" and key not in marker_fields:
                    marker_fields.append(key)
    markers = max(len(row["markers"]) for row in rows)
    header = ["point", *params, "jobs", "succeeded", "runtime_s_mean", "runtime_s_std"]
    header += [f"marker_{m + 1}_{f}" for m in range(markers) for f in marker_fields]

    def line(row: dict[str, Any]) -> list[str]:
        values = [row["point"], *(row["params"][p] for p in params), row["jobs"],
                  row["succeeded"], row["runtime_s_mean"], row["runtime_s_std"]]
        for m in range(markers):
            entry = row["markers"][m] if m < len(row["markers"]) else {}
            values += [entry.get(f) for f in marker_fields]
        return [csv_cell(v) for v in values]

    return write_csv(header, map(line, rows))
