"""The simulated capture: which camera sees which marker, and the noisy measurements it takes.

Generic over the scene's sensor (``engine.sensors``: bearings ``(T, M, C)`` in the plane,
pixel centroids ``(T, M, C, 2)`` for pinhole cameras) and over its occluders (planar segments,
``engine.geometry.occluded``; in 3D an object with ``occluded(points, cameras)``, such as
``engine.occluders.Occluders3D``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.geometry import BoolArray, FloatArray, occluded
from engine.scene import Scene
from engine.sensors import Sensor


@dataclass(frozen=True)
class Capture:
    """What the cameras delivered, time-major.

    measured ``(T, M, C, *Z)``: the measurement (``Z = sensor.measurement_shape``), NaN when not
    observed; stored and served under ``sensor.measurement_name`` (``bearings_rad``...).
    occluded ``(T, M, C)``: the sight line crosses an obstacle.
    visible ``(T, M, C)``: a measurement was taken (not occluded, not facing away, in view and
    range, not dropped, defined, and the marker has a truth there).
    undefined ``(T, M, C)``: the marker sat where the camera has no measurement of it (exactly
    on a bearing camera).
    """

    measured: FloatArray
    occluded: BoolArray
    visible: BoolArray
    undefined: BoolArray


def canonical(sensor: Sensor, measured: FloatArray) -> FloatArray:
    """Measurements in the sensor's canonical range: ``sensor.residual(z, 0)`` (a bearing
    wrapped to (-pi, pi], a pixel centroid as it is)."""
    return sensor.residual(measured, np.zeros_like(measured))


def _per_component(sensor: Sensor, cells: np.ndarray) -> np.ndarray:
    """A per-camera ``(..., C)`` array broadcastable over the measurement's components."""
    return cells.reshape(*cells.shape, *(1,) * len(sensor.measurement_shape))


def simulate_capture(scene: Scene, rng: np.random.Generator) -> Capture:
    """z = h(x) + v, v ~ N(0, noise_std_c^2) per component (then in the sensor's canonical range:
    bearings wrapped), or NaN.

    A measurement is missing when the sight line crosses an occluder, the marker faces away
    from the camera (``scene.normals``), is outside the camera's view or range, at random with
    probability ``dropout_p``, or where the truth itself is missing. Draws: the noise
    ``standard_normal((T, M, C, *Z))``, then the dropout ``random((T, M, C))``.
    """
    truth = scene.truth_m
    assert truth is not None, "simulation needs a truth"
    sensor = scene.sensor
    cameras_m = sensor.positions_m
    known = np.asarray(~np.isnan(truth).any(axis=-1))
    safe_truth = np.where(known[..., None], truth, 0.0)
    true_measured = sensor.project(safe_truth)
    cells = true_measured.shape[:3]
    undefined = np.isnan(true_measured.reshape(*cells, -1)).any(axis=-1) & known[..., None]
    if isinstance(scene.occluders, np.ndarray):
        blocked = occluded(safe_truth, cameras_m, scene.occluders)
    else:
        blocked = scene.occluders.occluded(safe_truth, cameras_m)
    hidden = blocked & known[..., None]
    visible: BoolArray = np.asarray(known[..., None] & ~hidden & sensor.visible(safe_truth))
    if scene.normals is not None and scene.visibility_half_angle_deg is not None:
        from engine.occluders import facing_away

        visible = visible & ~facing_away(
            safe_truth, scene.normals, cameras_m, scene.visibility_half_angle_deg
        )
    # Noise and dropout are drawn for every (frame, marker, camera) so that the draws of one
    # cell never depend on what another cell saw.
    noise = rng.standard_normal(true_measured.shape) * _per_component(sensor, sensor.noise_std)
    dropped = np.asarray(rng.random(cells) < scene.dropout_p)
    visible = np.asarray(visible & ~dropped)
    measured = np.where(
        _per_component(sensor, visible),
        canonical(sensor, np.nan_to_num(true_measured) + noise),
        np.nan,
    )
    return Capture(measured=measured, occluded=hidden, visible=visible, undefined=undefined)


def recorded_capture(scene: Scene) -> Capture:
    """The capture of client-sent measurements: visible wherever a camera's measurement is
    given (every component)."""
    assert scene.recorded is not None
    sensor = scene.sensor
    measured = canonical(sensor, scene.recorded)
    cells = measured.shape[:3]
    visible: BoolArray = np.asarray(~np.isnan(measured.reshape(*cells, -1)).any(axis=-1))
    none = np.zeros_like(visible)
    return Capture(
        measured=np.where(_per_component(sensor, visible), measured, np.nan),
        occluded=none,
        visible=visible,
        undefined=none,
    )
