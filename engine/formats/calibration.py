"""Camera calibrations in: a lab's own cameras as ``engine.sensors.pinhole.PinholeCamera`` and
as the scene's ``PinholeCameraSpec`` list.

Two formats, both in OpenCV's conventions (x_cam = R(rvec) x_world + t; Brown-Conrady
distortion k1 k2 p1 p2 k3; pixels from the top-left corner):

- **aniposelib / Pose2Sim TOML**: one table per camera (aniposelib writes ``[cam_0]``,
  ``[cam_1]``...; Pose2Sim names them after the camera) with ``name``, ``size = [w, h]``,
  ``matrix`` (3 x 3: fx, 0, cx / 0, fy, cy / 0, 0, 1), ``distortions`` (at most 5, OpenCV's
  order, missing trailing ones zero), ``rotation`` (Rodrigues vector) and ``translation``; a
  ``[metadata]`` table is ignored. Cameras keep the file's order (aniposelib's ``load`` sorts
  the table names instead: the same order for up to ten ``cam_N``). A ``fisheye = true``
  camera is refused (a different lens model).
- **OpenCV-style JSON**: a list of cameras (or ``{"cameras": [...]}``), each
  ``{"name", "image_size": [w, h], "camera_matrix": 3 x 3, "dist_coeffs": [k1, k2, p1, p2, k3]
  (fewer, or OpenCV's (1, 5) nesting, accepted), "rvec": [3], "tvec": [3]}``.

The translation is in the calibration's own unit (``unit``: Pose2Sim writes metres, aniposelib
the board's unit, often millimetres); it is converted to metres. A camera matrix with skew, or
a distortion model beyond k3 (rational, thin prism), is refused: ``PinholeCamera`` has neither.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from engine.formats.recording import FormatError
from engine.geometry import FloatArray
from engine.sensors.pinhole import PinholeCamera, rodrigues_rotation
from engine.spec import PinholeCameraSpec

Unit = Literal["m", "cm", "mm"]
UNIT_M: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


@dataclass(frozen=True)
class CalibratedCamera:
    """One camera as a calibration gives it (OpenCV's parameters, translation in metres)."""

    name: str
    image_size_px: tuple[int, int]
    matrix: FloatArray  # (3, 3)
    distortion: FloatArray  # (5,) k1 k2 p1 p2 k3
    rvec: FloatArray  # (3,) Rodrigues, world to camera
    translation_m: FloatArray  # (3,)


@dataclass(frozen=True)
class Calibration:
    """The cameras of a calibration file, in its order."""

    cameras: tuple[CalibratedCamera, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(camera.name for camera in self.cameras)

    def pinhole(self, noise_std_px: float | Sequence[float] | None = None) -> PinholeCamera:
        """The ``PinholeCamera`` sensor of these cameras (noise default: the sensor's)."""
        count = len(self.cameras)
        noise = np.zeros(0) if noise_std_px is None else np.broadcast_to(noise_std_px, (count,))
        return PinholeCamera(
            rotation=rodrigues_rotation(np.array([c.rvec for c in self.cameras])),
            translation_m=np.array([c.translation_m for c in self.cameras]),
            focal_px=np.array([[c.matrix[0, 0], c.matrix[1, 1]] for c in self.cameras]),
            principal_point_px=np.array([[c.matrix[0, 2], c.matrix[1, 2]] for c in self.cameras]),
            image_size_px=np.array([c.image_size_px for c in self.cameras], dtype=float),
            distortion=np.array([c.distortion for c in self.cameras]),
            noise_std_px=np.asarray(noise, dtype=float),
        )

    def camera_specs(self, noise_std_px: float | None = None) -> list[PinholeCameraSpec]:
        """The scene's ``cameras`` (``PinholeCameraSpec``, OpenCV extrinsics): a lab's own
        calibration defines the scene (``[s.model_dump() for s in ...]`` for a JSON spec)."""
        specs = []
        for camera in self.cameras:
            k1, k2, p1, p2, k3 = (float(v) for v in camera.distortion)
            fields: dict[str, Any] = {
                "kind": "pinhole",
                "rotation_rodrigues": tuple(float(v) for v in _canonical(camera.rvec)),
                "translation_m": tuple(float(v) for v in camera.translation_m),
                "fx_px": float(camera.matrix[0, 0]),
                "fy_px": float(camera.matrix[1, 1]),
                "principal_point_px": (float(camera.matrix[0, 2]), float(camera.matrix[1, 2])),
                "image_size_px": camera.image_size_px,
                "k1": k1,
                "k2": k2,
                "p1": p1,
                "p2": p2,
                "k3": k3,
                "noise_std_px": noise_std_px,
            }
            try:
                specs.append(PinholeCameraSpec.model_validate(fields))
            except ValidationError as error:
                problems = "; ".join(
                    f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()
                )
                raise ValueError(
                    f"camera {camera.name!r} is not a valid scene camera: {problems}"
                ) from None
        return specs


def read_calibration(
    source: str | Path | bytes, unit: Unit = "m", format: Literal["toml", "json"] | None = None
) -> Calibration:
    """The cameras of a TOML (aniposelib / Pose2Sim) or OpenCV-style JSON calibration (a path
    or the file's bytes); the format from ``format``, the suffix, or the content."""
    name = "<bytes>" if isinstance(source, bytes) else str(source)
    if unit not in UNIT_M:
        raise ValueError(f"unit must be one of {', '.join(UNIT_M)}, got {unit!r}")
    try:
        raw = source if isinstance(source, bytes) else Path(source).read_bytes()
    except OSError as error:
        raise FormatError(name, f"cannot read the file ({error.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(name, "not a text (UTF-8) file") from None
    if format is None:
        suffix = "" if isinstance(source, bytes) else Path(source).suffix.lower().lstrip(".")
        if suffix in ("json", "toml"):
            format = "json" if suffix == "json" else "toml"
        else:  # by content: JSON if it parses as JSON ("[cam_0]" opens TOML and JSON alike)
            try:
                json.loads(text)
                format = "json"
            except json.JSONDecodeError:
                format = "toml"
    scale = UNIT_M[unit]
    if format == "json":
        try:
            document = json.loads(text)
        except json.JSONDecodeError as error:
            raise FormatError(name, f"not JSON: {error}") from None
        if isinstance(document, Mapping) and "cameras" in document:
            document = document["cameras"]
        if not isinstance(document, list) or not document:
            raise FormatError(name, 'expected a non-empty list of cameras (or {"cameras": [...]})')
        keys = ("name", "image_size", "camera_matrix", "dist_coeffs", "rvec", "tvec")
        entries = [(f"camera {k}", entry, keys) for k, entry in enumerate(document)]
    else:
        try:
            tables = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise FormatError(name, f"not TOML: {error}") from None
        keys = ("name", "size", "matrix", "distortions", "rotation", "translation")
        entries = [
            (f"[{table}]", entry, keys)
            for table, entry in tables.items()
            if table != "metadata" and isinstance(entry, Mapping)
        ]
        if not entries:
            raise FormatError(name, "no camera table (aniposelib's [cam_0], Pose2Sim's [name])")
    cameras = tuple(_camera(name, where, entry, keys, scale) for where, entry, keys in entries)
    names = [camera.name for camera in cameras]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise FormatError(name, f"camera names must be unique; repeated: {', '.join(repeated)}")
    return Calibration(cameras)


def _camera(
    source: str, where: str, entry: Any, keys: tuple[str, ...], scale: float
) -> CalibratedCamera:
    if not isinstance(entry, Mapping):
        raise FormatError(source, f"{where}: a camera must be a table / object")
    name_key, size_key, matrix_key, dist_key, rvec_key, tvec_key = keys
    label = str(entry.get(name_key, ""))
    where = f"{where} ({label})" if label and label not in where else where
    absent = [key for key in keys if key not in entry]
    if absent:
        raise FormatError(source, f"{where}: missing {', '.join(absent)}")
    if entry.get("fisheye"):
        raise FormatError(source, f"{where}: a fisheye camera (no pinhole model for it)")
    try:
        matrix = np.asarray(entry[matrix_key], dtype=float)
        distortion = np.asarray(entry[dist_key], dtype=float).ravel()
        rvec = np.asarray(entry[rvec_key], dtype=float).ravel()
        tvec = np.asarray(entry[tvec_key], dtype=float).ravel()
        size = np.asarray(entry[size_key], dtype=float).ravel()
    except (TypeError, ValueError) as error:
        raise FormatError(source, f"{where}: not numbers ({error})") from None
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise FormatError(source, f"{where}: {matrix_key} must be a finite 3 x 3 matrix")
    if not np.allclose(matrix[2], (0.0, 0.0, 1.0)) or matrix[1, 0] != 0:
        raise FormatError(source, f"{where}: {matrix_key}'s last row must be 0, 0, 1")
    if abs(matrix[0, 1]) > 1e-9 * abs(matrix[0, 0]):
        raise FormatError(source, f"{where}: {matrix_key} has skew (not supported)")
    if not (matrix[0, 0] > 0 and matrix[1, 1] > 0):
        raise FormatError(source, f"{where}: focal lengths must be positive")
    if len(distortion) > 5 and np.any(distortion[5:] != 0):
        raise FormatError(
            source, f"{where}: {dist_key} beyond k3 (rational / thin prism) is not supported"
        )
    padded = np.zeros(5)
    padded[: min(len(distortion), 5)] = distortion[:5]
    if rvec.shape != (3,) or tvec.shape != (3,):
        raise FormatError(source, f"{where}: {rvec_key} and {tvec_key} must have 3 numbers")
    if size.shape != (2,) or not (size >= 1).all() or np.any(size != np.round(size)):
        raise FormatError(source, f"{where}: {size_key} must be two positive whole numbers")
    if not (np.isfinite(padded).all() and np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        raise FormatError(source, f"{where}: non-finite values")
    return CalibratedCamera(
        name=label,
        image_size_px=(int(size[0]), int(size[1])),
        matrix=matrix,
        distortion=padded,
        rvec=rvec,
        translation_m=tvec * scale,
    )


def _canonical(rvec: FloatArray) -> FloatArray:
    """The same rotation with an angle in [0, pi] (what the spec's angle bounds accept)."""
    if np.linalg.norm(rvec) <= np.pi:
        return rvec
    return np.asarray(Rotation.from_rotvec(rvec).as_rotvec(), dtype=float)


def calibration_json(calibration: Calibration) -> str:
    """The OpenCV-style JSON of ``calibration`` (the schema ``read_calibration`` reads; the
    translation in metres)."""
    return json.dumps(
        [
            {
                "name": camera.name,
                "image_size": list(camera.image_size_px),
                "camera_matrix": camera.matrix.tolist(),
                "dist_coeffs": camera.distortion.tolist(),
                "rvec": camera.rvec.tolist(),
                "tvec": camera.translation_m.tolist(),
            }
            for camera in calibration.cameras
        ],
        indent=1,
    )
