"""The narrow interface every estimator implements.

A filter is a function ``(problem, spec, rng, hooks) -> FilterOutput``. It sees the
measurements and the sensor that took them (``engine.sensors``), never the truth. Per-frame
posteriors are exposed to observers as weighted samples (a particle cloud, or draws from a
Gaussian), so metrics that need the truth (posterior mass near it) and cloud snapshots are
computed outside the filter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from engine.errors import Cancelled
from engine.geometry import BoolArray, FloatArray
from engine.sensors import BearingCamera, Sensor
from engine.spec import FilterSpec

if TYPE_CHECKING:  # collectors import this module
    from engine.filters.collectors import CloudHistory, OutputBuffers


@dataclass(frozen=True)
class TrackingProblem:
    """What a filter is given.

    sensor: the C cameras as their measurement model (``engine.sensors.Sensor``: what filters
    call, never a camera model directly); measured ``(T, M, C, *Z)`` (Z =
    ``sensor.measurement_shape``; NaN = not observed); prior_mean_m ``(M, D)`` (the prior is
    N(prior_mean_m, prior_std_m^2 I)), frame_period_s.
    """

    sensor: Sensor
    measured: FloatArray
    prior_mean_m: FloatArray
    frame_period_s: float

    @classmethod
    def of_bearings(
        cls,
        bearings_rad: FloatArray,
        cameras_m: FloatArray,
        noise_std_rad: FloatArray,
        prior_mean_m: FloatArray,
        frame_period_s: float,
    ) -> TrackingProblem:
        """A planar problem: bearings ``(T, M, C)`` of all-seeing bearing cameras at
        ``cameras_m`` ``(C, 2)`` with noise std ``noise_std_rad`` ``(C,)``."""
        sensor = BearingCamera(positions_m=cameras_m, noise_std_rad=noise_std_rad)
        return cls(sensor, bearings_rad, prior_mean_m, frame_period_s)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(T, M, C)."""
        t, m, c = self.measured.shape[:3]
        return t, m, c

    @property
    def dimension(self) -> int:
        """D, the dimension of marker positions (from the prior's positions ``(M, D)``)."""
        return int(self.prior_mean_m.shape[-1])


@dataclass(frozen=True)
class FilterOutput:
    """Per frame and marker: posterior mean ``(T, M, D)``, covariance ``(T, M, D, D)``,
    effective sample size ``(T, M)`` (for the Kalman family: the number of posterior draws S
    handed to observers), whether the marker's filter
    resampled ``(T, M)``, and whether its update was degenerate ``(T, M)`` (every particle's
    likelihood underflowed, or a singular innovation: the estimate fell back on the prediction
    or on the best particles)."""

    estimates_m: FloatArray
    covariances_m2: FloatArray
    ess: FloatArray
    resampled: BoolArray
    degenerate: BoolArray


FrameObserver = Callable[[int, FloatArray, FloatArray], None]
"""Called as ``observer(k, positions_m (N, M, D), weights (N, M))`` with each frame's posterior.

The arrays are the filter's own, valid during the call: an observer copies what it keeps."""


@dataclass(frozen=True)
class FilterHooks:
    """Progress report (frames done, total), a stop check between frames, and observers."""

    progress: Callable[[int, int], None] | None = None
    should_stop: Callable[[], bool] | None = None
    observers: tuple[FrameObserver, ...] = field(default_factory=tuple)

    def frame_done(self, frame: int, frames: int) -> None:
        """Report progress after ``frame``; raise Cancelled if asked to stop."""
        if self.progress is not None:
            self.progress(frame + 1, frames)
        if self.should_stop is not None and frame + 1 < frames and self.should_stop():
            raise Cancelled(f"stopped after frame {frame + 1} of {frames}")

    def observe(self, frame: int, positions_m: FloatArray, weights: FloatArray) -> None:
        """Hand the frame's weighted posterior sample to every observer."""
        for observer in self.observers:
            observer(frame, positions_m, weights)


Filter = Callable[[TrackingProblem, FilterSpec, np.random.Generator, FilterHooks], FilterOutput]


class Cloud(Protocol):
    """A set of particle filters over ``markers``, advanced one frame at a time: what the
    particle methods build (``engine.filters.FILTERS[m].clouds``) and the smoothers read.

    States have K columns (one per marker for per-marker filters, one for a rigid pose) of
    dimension D."""

    markers: NDArray[np.intp]

    def step(self, frame: int, out: OutputBuffers) -> tuple[FloatArray, FloatArray]:
        """Advance to ``frame``, fill its outputs; return positions ``(N, M', D)``, weights
        ``(N, M')`` of its markers."""
        ...

    def record_history(self, frames: int) -> CloudHistory:
        """Keep every frame's states ``(T, N, K, D)``, log-weights and parents from now on
        (for an offline smoother); called before the first step."""
        ...

    def backward_kernel(self) -> tuple[FloatArray, FloatArray]:
        """(F, Q_b) of the transition density N(x_{k+1}; F x_k, Q_b) of a column's state, from
        its motion model (``engine.motion_models``): what backward simulation evaluates."""
        ...

    def positions_of_states(self, states: FloatArray) -> FloatArray:
        """Marker positions ``(S, M', D)`` of recorded states ``(S, K, D_state)``."""
        ...
