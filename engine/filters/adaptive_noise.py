"""Self-tuning process noise for particle filters: the noise level is part of the state.

Every particle i carries log-scales lambda_i = (lambda_i1, ..., lambda_iK) of K noise channels
(for the rigid pose: linear and angular acceleration); its process noise of channel j is
sigma_j exp(lambda_ij), sigma_j the spec's base level. The log-scales follow their own slow
random walk, lambda_k = clip(lambda_{k-1} + tau eta_k), eta ~ N(0, I), bounded to
[log LOW, log HIGH], and are resampled with the particles: the self-organising state-space model
of Kitagawa (1998, JASA 93: 1203-1215), the noise parameters learnt by the particle filter
itself with artificial parameter dynamics (Liu & West 2001, in Doucet, de Freitas & Gordon,
"Sequential Monte Carlo Methods in Practice", ch. 10). At the start the log-scales are spread
uniformly over the range, so every level is represented and selection picks those the data
need; a particle whose level is too low cannot follow a fast motion and dies, one whose level
is too high scatters its offspring, and the random walk keeps the levels explored when the
motion changes. The pose cloud is a scale mixture of Gaussians in its process noise (heavier
tails than any one level).

The same object serves any number of channels, so the SE(3) pose filter uses it unchanged
(K = 2 as here, or one per rotation axis).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from engine.geometry import FloatArray

SCALE_LOW, SCALE_HIGH = 0.5, 16.0
"""Range of the noise multiplier exp(lambda): 1/2 to 16 times the base level."""
LOG_SCALE_STEP = 0.1
"""tau, the per-frame std of the log-scale random walk."""

PRIOR_SPREAD_HIGH = 16.0
"""The prior spread of a velocity channel is its base times a multiplier drawn log-uniformly in
[1, PRIOR_SPREAD_HIGH] per particle (a scale-mixture prior: a fast initial spin is covered)."""


class AdaptiveNoise:
    """Per-particle log-scales ``(N, K)`` of K process-noise channels."""

    def __init__(self, particles: int, channels: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.log_scales = rng.uniform(
            math.log(SCALE_LOW), math.log(SCALE_HIGH), (particles, channels)
        )

    def scales(self) -> FloatArray:
        """exp(lambda) ``(N, K)``: each particle's multiplier of each channel's base noise."""
        return np.exp(self.log_scales)

    def propagate(self) -> None:
        """lambda_k = clip(lambda_{k-1} + tau eta_k) to [log LOW, log HIGH]."""
        self.log_scales += LOG_SCALE_STEP * self.rng.standard_normal(self.log_scales.shape)
        np.clip(self.log_scales, math.log(SCALE_LOW), math.log(SCALE_HIGH), out=self.log_scales)

    def resample(self, ancestors: NDArray[np.intp]) -> None:
        """Follow the particles' resampling."""
        self.log_scales = self.log_scales[ancestors]

    def posterior_scales(self, weights: FloatArray) -> FloatArray:
        """Posterior RMS multiplier per channel, sqrt(sum_i w_i exp(2 lambda_i)): ``(K,)``
        (the multiplier of the process variance the cloud uses on average)."""
        rms: FloatArray = np.sqrt(weights @ np.exp(2 * self.log_scales))
        return rms


def prior_spread_multipliers(particles: int, rng: np.random.Generator) -> FloatArray:
    """Per-particle multipliers ``(N,)`` of a velocity prior's std, log-uniform in
    [1, PRIOR_SPREAD_HIGH]."""
    multipliers: FloatArray = np.exp(rng.uniform(0.0, math.log(PRIOR_SPREAD_HIGH), particles))
    return multipliers
