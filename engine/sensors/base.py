"""The measurement-model interface every sensor kind implements.

A sensor is a frozen record of C cameras of one kind. It maps marker positions ``(..., M, D)``
(D = the scene's dimension, the sensor's ``dimension``) to measurements ``(..., M, C, *Z)``,
``Z = measurement_shape`` (``()`` for a bearing, ``(2,)`` for a pixel centroid), and gives what
the filters, the bound and the simulation need of it:

- ``project(points)``: h(x), the noise-free measurement, ``(..., M, C, *Z)`` (NaN where
  undefined: a point on the camera);
- ``jacobian(points)``: dh/dx at the points, ``(..., M, C, *Z, D)`` (non-finite where undefined);
- ``singular(points)``: ``(..., M, C)`` where h cannot be linearised (the filters drop that
  camera from the update and flag the marker degenerate);
- ``visible(points)``: ``(..., M, C)`` where the camera sees the point as its own geometry
  allows (defined, in the field of view, in range); occluders are ``engine.geometry.occluded``;
- ``residual(measured, predicted)``: z - h(x) in the measurement space (wrapped for angles);
- ``sample_mean(Z, weights)``: the weighted mean of measurements ``(M, S, C, *Z)`` over the
  sample axis S (sigma points), ``(M, C, *Z)``;
- ``log_likelihood(positions, measured)``: log p(z | x) up to a constant per marker for positions
  ``(N, M, D)`` and one frame's measurements ``(M, C, *Z)`` (NaN = not seen): ``(N, M)``;
- ``positions_m``: ``(C, D)`` the cameras' centres;
- ``noise_std``: ``(C,)`` the noise std of each camera's measurement components (Gaussian,
  independent components).

The registry ``engine.sensors.SENSORS`` names the kinds; a filter asks the problem for its
sensor (``TrackingProblem.sensor``) and never calls a camera model directly.
"""

from __future__ import annotations

from typing import ClassVar, Protocol

from engine.geometry import BoolArray, FloatArray

CAMERA_CLEARANCE_M = 1e-9
"""A camera closer than this to the point a measurement is linearised at has no usable
measurement (its Jacobian is unbounded there)."""


class Sensor(Protocol):
    """C cameras of one kind: the measurement model of the tracking problem (module docstring)."""

    kind: ClassVar[str]
    measurement_shape: ClassVar[tuple[int, ...]]

    @property
    def positions_m(self) -> FloatArray:
        """``(C, D)`` the cameras' centres (the sight lines occlusion is tested on)."""
        ...

    @property
    def dimension(self) -> int:
        """D, the dimension of the points it measures."""
        ...

    @property
    def cameras(self) -> int:
        """C."""
        ...

    @property
    def noise_std(self) -> FloatArray:
        """``(C,)`` measurement noise std, in the measurement's unit."""
        ...

    def project(self, points_m: FloatArray) -> FloatArray: ...

    def jacobian(self, points_m: FloatArray) -> FloatArray: ...

    def singular(self, points_m: FloatArray) -> BoolArray: ...

    def visible(self, points_m: FloatArray) -> BoolArray: ...

    def residual(self, measured: FloatArray, predicted: FloatArray) -> FloatArray: ...

    def sample_mean(self, samples: FloatArray, weights: FloatArray) -> FloatArray: ...

    def log_likelihood(self, positions_m: FloatArray, measured: FloatArray) -> FloatArray: ...
