"""Motion models of the per-marker filters: how a marker's state moves from frame to frame.

A model is a small frozen dataclass with ``state_dim`` D (the first two state components are
the position in metres), ``sample_prior`` and ``propagate`` on ``(N, M, D)`` states. The registry
maps a spec name to a factory ``(FilterSpec, frame_period_s) -> model``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.geometry import FloatArray
from engine.spec import FilterSpec


class MotionModel(Protocol):
    """x_k ~ p(x_k | x_{k-1}) for every particle of every marker."""

    @property
    def state_dim(self) -> int:
        """D, the state dimension."""
        ...

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        """Initial states ``(N, M, D)`` around ``mean_m`` ``(M, 2)``."""
        ...

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Next states ``(N, M, D)`` (may reuse the input array)."""
        ...


@dataclass(frozen=True)
class RandomWalk:
    """x_k = x_{k-1} + sigma_w w_k, w_k ~ N(0, I_2): the thesis' model."""

    step_std_m: float
    state_dim: int = 2

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        return mean_m + std_m * rng.standard_normal((particles, *mean_m.shape))

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        states += self.step_std_m * rng.standard_normal(states.shape)
        return states


def _random_walk(spec: FilterSpec, frame_period_s: float) -> RandomWalk:
    return RandomWalk(step_std_m=spec.process_noise_m)


MOTION_MODELS: dict[str, Callable[[FilterSpec, float], MotionModel]] = {
    "random_walk": _random_walk,
}
