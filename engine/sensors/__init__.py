"""Measurement models by kind: ``SENSORS[kind]`` is a frozen record of C cameras of that kind
implementing ``engine.sensors.base.Sensor`` (project, jacobian, singular, visible, residual,
sample_mean, log_likelihood). A new camera kind is one module here and one entry below."""

from engine.sensors.base import CAMERA_CLEARANCE_M, Sensor
from engine.sensors.bearing import BearingCamera
from engine.sensors.pinhole import PinholeCamera

SENSORS: dict[str, type[Sensor]] = {
    "bearing": BearingCamera,
    "pinhole": PinholeCamera,
}

__all__ = ["CAMERA_CLEARANCE_M", "SENSORS", "BearingCamera", "PinholeCamera", "Sensor"]
