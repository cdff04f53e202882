"""The simulated capture: which camera sees which marker, and the noisy bearings it measures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.geometry import BoolArray, FloatArray, occluded, wrap_angle
from engine.scene import Scene


@dataclass(frozen=True)
class Capture:
    """What the cameras delivered, time-major.

    bearings_rad ``(T, M, C)``: measured bearing, NaN when not observed.
    occluded ``(T, M, C)``: the sight line crosses an obstacle.
    visible ``(T, M, C)``: a bearing was measured (not occluded, in view and range, not dropped,
    defined, and the marker has a truth there).
    undefined ``(T, M, C)``: the marker sat exactly on the camera (no bearing exists).
    """

    bearings_rad: FloatArray
    occluded: BoolArray
    visible: BoolArray
    undefined: BoolArray


def simulate_capture(scene: Scene, rng: np.random.Generator) -> Capture:
    """Bearings z = wrap(atan2(y - y_c, x - x_c) + v), v ~ N(0, noise_std_rad_c^2), or NaN.

    A measurement is missing when the sight line crosses an obstacle, the marker is outside
    the camera's field of view or range, at random with probability ``dropout_p``, or where
    the truth itself is missing.
    """
    truth = scene.truth_m
    assert truth is not None, "simulation needs a truth"
    sensor = scene.sensor
    known = np.asarray(~np.isnan(truth).any(axis=-1))
    safe_truth = np.where(known[..., None], truth, 0.0)
    true_bearings = sensor.project(safe_truth)
    undefined = np.isnan(true_bearings) & known[..., None]
    hidden = occluded(safe_truth, sensor.positions_m, scene.obstacles_m) & known[..., None]
    visible = known[..., None] & ~hidden & sensor.visible(safe_truth)
    # Noise and dropout are drawn for every (frame, marker, camera) so that the draws of one
    # cell never depend on what another cell saw.
    noise = rng.standard_normal(true_bearings.shape) * sensor.noise_std
    dropped = rng.random(true_bearings.shape) < scene.dropout_p
    visible &= ~dropped
    measured = np.where(visible, wrap_angle(np.nan_to_num(true_bearings) + noise), np.nan)
    return Capture(bearings_rad=measured, occluded=hidden, visible=visible, undefined=undefined)


def recorded_capture(scene: Scene) -> Capture:
    """The capture of client-sent bearings: visible wherever a bearing is given."""
    assert scene.recorded_bearings_rad is not None
    measured = wrap_angle(scene.recorded_bearings_rad)
    visible = ~np.isnan(measured)
    none = np.zeros_like(visible)
    return Capture(
        bearings_rad=np.where(visible, measured, np.nan),
        occluded=none,
        visible=visible,
        undefined=none,
    )
