"""A scene as arrays: what the simulation and the filters compute with."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.body_motion import (
    marker_normals_over_time,
    marker_truth,
    self_occlusion_half_angle_deg,
)
from engine.errors import NonFiniteResult
from engine.geometry import BoolArray, FloatArray
from engine.sensors import SENSORS, Sensor
from engine.spec import SceneSpec


class Occluders(Protocol):
    """Opaque geometry of a 3D scene (``engine.occluders.Occluders3D``)."""

    def occluded(self, points_m: FloatArray, cameras_m: FloatArray) -> BoolArray:
        """``(..., M, C)``: the open segment camera -> point crosses an occluder."""
        ...


@dataclass(frozen=True)
class Scene:
    """The cameras as their measurement model (``sensor``, an ``engine.sensors`` record of C
    cameras), the occluders (planar segments ``(K, 2, 2)``, or an object with
    ``occluded(points, cameras)`` in 3D), truth ``(T, M, D)`` (NaN where unknown).

    ``recorded`` ``(T, M, C, *Z)`` is set when the client sent measurements; then the capture
    is not simulated and ``truth_m`` may be None. ``normals`` ``(T, M, D)``: the markers' outward
    surface normals in the world (None: omnidirectional markers); with
    ``visibility_half_angle_deg``, a marker is hidden from a camera behind its surface
    (``engine.occluders.facing_away``).
    """

    sensor: Sensor
    occluders: FloatArray | Occluders
    truth_m: FloatArray | None
    recorded: FloatArray | None
    frame_period_s: float
    dropout_p: float
    normals: FloatArray | None = None
    visibility_half_angle_deg: float | None = None

    @property
    def frames(self) -> int:
        """T."""
        source = self.truth_m if self.truth_m is not None else self.recorded
        assert source is not None
        return int(source.shape[0])

    @property
    def markers(self) -> int:
        """M."""
        source = self.truth_m if self.truth_m is not None else self.recorded
        assert source is not None
        return int(source.shape[1])

    @property
    def cameras(self) -> int:
        """C."""
        return self.sensor.cameras

    @property
    def dimension(self) -> int:
        """D, the dimension of positions (2: the planar scene, 3: pinhole cameras)."""
        return self.sensor.dimension

    @property
    def cameras_m(self) -> FloatArray:
        """``(C, D)`` the cameras' centres."""
        return self.sensor.positions_m

    @property
    def obstacles_m(self) -> FloatArray:
        """``(K, 2, 2)`` the planar segment obstacles (none in a 3D scene)."""
        if isinstance(self.occluders, np.ndarray):
            return self.occluders
        return np.zeros((0, 2, 2))


def _nullable(values: object) -> FloatArray:
    array = np.array(values, dtype=object)
    return np.where(array == None, np.nan, array).astype(float)  # noqa: E711 - elementwise


def scene_sensor(spec: SceneSpec) -> Sensor:
    """The scene's cameras as their measurement model: ``SENSORS[kind].from_specs`` with the
    scene's noise level as the default of a camera that gives none."""
    kind = spec.cameras[0].kind
    default = spec.noise_std_rad if kind == "bearing" else spec.noise_std_px
    return SENSORS[kind].from_specs(spec.cameras, default)


def scene_occluders(spec: SceneSpec) -> FloatArray | Occluders:
    """Planar scenes: the segment obstacles ``(K, 2, 2)``; 3D scenes: ``Occluders3D``."""
    if spec.dimension == 2:
        return np.array([[o.start_m, o.end_m] for o in spec.obstacles], dtype=float).reshape(
            -1, 2, 2
        )
    from engine.occluders import Occluders3D

    boxes = [(o.centre_m, o.size_m, o.yaw_rad) for o in spec.occluders if o.kind == "box"]
    polygons = [o.vertices_m for o in spec.occluders if o.kind == "polygon"]
    return Occluders3D.from_boxes_and_polygons(boxes, polygons)


def build_scene(spec: SceneSpec) -> Scene:
    """Turn a validated scene spec into arrays (generating the truth of a simulated scene)."""
    truth: FloatArray | None
    recorded: FloatArray | None = None
    normals: FloatArray | None = None
    half_angle_deg: float | None = None
    if spec.recording is not None:
        recorded = _nullable(spec.recording.measurements)
        truth = None if spec.recording.truth_m is None else _nullable(spec.recording.truth_m)
    else:
        assert spec.motion is not None
        half_angle_deg = self_occlusion_half_angle_deg(spec.body, spec.motion)
        if half_angle_deg is not None:
            normals = marker_normals_over_time(
                spec.body, spec.motion, spec.frames, spec.frame_period_s
            )
        if spec.motion.kind == "explicit":
            truth = _nullable(spec.motion.positions_m)
        else:
            truth = marker_truth(
                spec.body, spec.motion, spec.frames, spec.frame_period_s, spec.dimension
            )
            if not np.isfinite(truth).all():
                raise NonFiniteResult(
                    f"the truth generated from scene.body and scene.motion ('{spec.motion.kind}')"
                    " is not finite: the scene's magnitudes overflow"
                )
    return Scene(
        sensor=scene_sensor(spec),
        occluders=scene_occluders(spec),
        truth_m=truth,
        recorded=recorded,
        frame_period_s=spec.frame_period_s,
        dropout_p=spec.dropout_p,
        normals=normals,
        visibility_half_angle_deg=half_angle_deg,
    )
