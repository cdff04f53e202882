"""A scene as arrays: what the simulation and the filters compute with."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.body_motion import marker_truth
from engine.errors import NonFiniteResult
from engine.geometry import FloatArray
from engine.sensors import BearingCamera
from engine.spec import SceneSpec


@dataclass(frozen=True)
class Scene:
    """Cameras ``(C, ...)``, obstacles ``(K, 2, 2)``, truth ``(T, M, 2)`` (NaN where unknown).

    ``recorded_bearings_rad`` ``(T, M, C)`` is set when the client sent measurements; then the
    capture is not simulated and ``truth_m`` may be None.
    """

    cameras_m: FloatArray
    heading_rad: FloatArray
    fov_rad: FloatArray
    max_range_m: FloatArray
    noise_std_rad: FloatArray
    obstacles_m: FloatArray
    truth_m: FloatArray | None
    recorded_bearings_rad: FloatArray | None
    frame_period_s: float
    dropout_p: float

    @property
    def frames(self) -> int:
        """T."""
        source = self.truth_m if self.truth_m is not None else self.recorded_bearings_rad
        assert source is not None
        return int(source.shape[0])

    @property
    def markers(self) -> int:
        """M."""
        source = self.truth_m if self.truth_m is not None else self.recorded_bearings_rad
        assert source is not None
        return int(source.shape[1])

    @property
    def cameras(self) -> int:
        """C."""
        return int(self.cameras_m.shape[0])

    @property
    def dimension(self) -> int:
        """D, the dimension of positions (2: the planar scene; the cameras' coordinates)."""
        return int(self.cameras_m.shape[-1])

    @property
    def sensor(self) -> BearingCamera:
        """The scene's cameras as their measurement model (``engine.sensors``)."""
        return BearingCamera(
            positions_m=self.cameras_m,
            noise_std_rad=self.noise_std_rad,
            heading_rad=self.heading_rad,
            fov_rad=self.fov_rad,
            max_range_m=self.max_range_m,
        )


def _nullable(values: object) -> FloatArray:
    array = np.array(values, dtype=object)
    return np.where(array == None, np.nan, array).astype(float)  # noqa: E711 - elementwise


def build_scene(spec: SceneSpec) -> Scene:
    """Turn a validated scene spec into arrays (generating the truth of a simulated scene)."""
    cams = spec.cameras
    truth: FloatArray | None
    recorded: FloatArray | None = None
    if spec.recording is not None:
        recorded = _nullable(spec.recording.bearings_rad)
        truth = None if spec.recording.truth_m is None else _nullable(spec.recording.truth_m)
    else:
        assert spec.motion is not None
        if spec.motion.kind == "explicit":
            truth = _nullable(spec.motion.positions_m)
        else:
            truth = marker_truth(spec.body, spec.motion, spec.frames, spec.frame_period_s)
            if not np.isfinite(truth).all():
                raise NonFiniteResult(
                    f"the truth generated from scene.body and scene.motion ('{spec.motion.kind}')"
                    " is not finite: the scene's magnitudes overflow"
                )
    return Scene(
        cameras_m=np.array([c.position_m for c in cams], dtype=float),
        heading_rad=np.array([c.heading_rad for c in cams], dtype=float),
        fov_rad=np.array([c.fov_rad for c in cams], dtype=float),
        max_range_m=np.array(
            [np.inf if c.max_range_m is None else c.max_range_m for c in cams], dtype=float
        ),
        noise_std_rad=np.array(
            [spec.noise_std_rad if c.noise_std_rad is None else c.noise_std_rad for c in cams],
            dtype=float,
        ),
        obstacles_m=np.array([[o.start_m, o.end_m] for o in spec.obstacles], dtype=float).reshape(
            -1, 2, 2
        ),
        truth_m=truth,
        recorded_bearings_rad=recorded,
        frame_period_s=spec.frame_period_s,
        dropout_p=spec.dropout_p,
    )
