"""Motion models of the per-marker filters: how a marker's state moves from frame to frame.

A model is a small frozen dataclass: ``state_dim`` D (the first two state components are the
position in metres), ``sample_prior`` and ``propagate`` on ``(N, M, D)`` states for the particle
filters, and the same linear-Gaussian dynamics as matrices (``transition``, ``process_covariance``,
``prior_covariance``) for the Kalman family: x_k = F x_{k-1} + q_k, q_k ~ N(0, Q). The registry
maps a spec name to a factory ``(FilterSpec, frame_period_s) -> model``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.compiled import kernel
from engine.geometry import FloatArray
from engine.spec import FilterSpec


class MotionModel(Protocol):
    """x_k ~ p(x_k | x_{k-1}) for every particle of every marker."""

    @property
    def state_dim(self) -> int:
        """D, the state dimension."""
        ...

    def transition(self) -> FloatArray:
        """F ``(D, D)``."""
        ...

    def process_covariance(self) -> FloatArray:
        """Q ``(D, D)``."""
        ...

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        """Prior covariance ``(D, D)`` of one marker's state."""
        ...

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        """Initial states ``(N, M, D)`` around the positions ``mean_m`` ``(M, 2)``."""
        ...

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Next states ``(N, M, D)`` (may reuse the input array)."""
        ...


@dataclass(frozen=True)
class RandomWalk:
    """x_k = x_{k-1} + sigma_w w_k, w_k ~ N(0, I_2): the thesis' model (F = I, Q = sigma_w^2 I)."""

    step_std_m: float

    @property
    def state_dim(self) -> int:
        return 2

    def transition(self) -> FloatArray:
        return np.eye(2)

    def process_covariance(self) -> FloatArray:
        return self.step_std_m**2 * np.eye(2)

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        return position_std_m**2 * np.eye(2)

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        return mean_m + std_m * rng.standard_normal((particles, *mean_m.shape))

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        states = np.ascontiguousarray(states)
        _add_scaled_normals(states.reshape(-1), self.step_std_m, rng)
        return states


@dataclass(frozen=True)
class ConstantVelocity:
    """Nearly-constant velocity, state (x, y, v_x, v_y), piecewise-constant white acceleration.

    With a ~ N(0, sigma_a^2 I) held over a frame of dt seconds:
    p_k = p_{k-1} + dt v_{k-1} + dt^2/2 a,  v_k = v_{k-1} + dt a, so
    F = [[I, dt I], [0, I]],  Q = sigma_a^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]].
    The prior velocity is N(0, prior_velocity_std^2 I).
    """

    accel_std_m_s2: float
    frame_period_s: float
    prior_velocity_std_m_s: float

    @property
    def state_dim(self) -> int:
        return 4

    def transition(self) -> FloatArray:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = self.frame_period_s
        return f

    def process_covariance(self) -> FloatArray:
        dt, var = self.frame_period_s, self.accel_std_m_s2**2
        block = var * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        covariance: FloatArray = np.kron(block, np.eye(2)).astype(float)
        return covariance

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        return np.diag([position_std_m**2] * 2 + [self.prior_velocity_std_m_s**2] * 2)

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        states = np.empty((particles, mean_m.shape[0], 4))
        states[..., :2] = mean_m + std_m * rng.standard_normal((particles, *mean_m.shape))
        states[..., 2:] = self.prior_velocity_std_m_s * rng.standard_normal(
            (particles, *mean_m.shape)
        )
        return states

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        states = np.ascontiguousarray(states)
        _add_constant_velocity_step(
            states.reshape(-1, 4), self.frame_period_s, self.accel_std_m_s2, rng
        )
        return states


@kernel
def _add_scaled_normals(values: FloatArray, scale: float, rng: np.random.Generator) -> None:
    """values += scale * rng.standard_normal(values.shape), without the temporary."""
    for i in range(values.size):
        values[i] += scale * rng.standard_normal()


@kernel
def _add_constant_velocity_step(
    states: FloatArray, dt: float, accel_std: float, rng: np.random.Generator
) -> None:
    """One step of ``ConstantVelocity`` on ``(N M, 4)`` rows, accelerations drawn row by row
    as ``rng.standard_normal((N M, 2))`` would draw them."""
    half_dt2 = dt * dt / 2
    for i in range(states.shape[0]):
        ax = accel_std * rng.standard_normal()
        ay = accel_std * rng.standard_normal()
        states[i, 0] += dt * states[i, 2] + half_dt2 * ax
        states[i, 1] += dt * states[i, 3] + half_dt2 * ay
        states[i, 2] += dt * ax
        states[i, 3] += dt * ay


def _random_walk(spec: FilterSpec, frame_period_s: float) -> RandomWalk:
    return RandomWalk(step_std_m=spec.process_noise_m)


def _constant_velocity(spec: FilterSpec, frame_period_s: float) -> ConstantVelocity:
    return ConstantVelocity(
        accel_std_m_s2=spec.accel_noise_m_s2,
        frame_period_s=frame_period_s,
        prior_velocity_std_m_s=spec.prior_velocity_std_m_s,
    )


MOTION_MODELS: dict[str, Callable[[FilterSpec, float], MotionModel]] = {
    "random_walk": _random_walk,
    "constant_velocity": _constant_velocity,
}
