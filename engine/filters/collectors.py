"""What a particle cloud's step records, kept out of the step (as nchopin/particles keeps it in
``summaries.collect`` and ``hist.save``), so that the step reads as the algorithm.

A cloud's ``step`` propagates, weights and resamples; it hands what it computed to two
collectors:

- ``OutputBuffers.collect``: the run's per-frame outputs for all M markers (posterior mean and
  covariance of the weighted cloud, ESS, whether the column resampled, whether its update was
  degenerate), filled column by column by the clouds;
- ``CloudHistory.save`` / ``save_ancestors``: what the offline smoothers need of every frame,
  recorded only when a smoother asked for it (``NO_HISTORY`` otherwise: saving is a no-op).

Collecting never draws from a Generator and never changes the cloud: a run's numbers are the
same whatever is collected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.filters.base import FilterOutput
from engine.geometry import BoolArray, FloatArray


def weighted_moments(positions_m: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Posterior mean ``(M, D)`` and covariance ``(M, D, D)`` of a weighted cloud ``(N, M, D)``.

    mu = sum_i w_i x_i, Sigma = sum_i w_i (x_i - mu)(x_i - mu)^T.
    """
    markers, d = positions_m.shape[1:]
    mean, cov = np.empty((markers, d)), np.empty((markers, d, d))
    if d == 3:
        _weighted_moments_3d(positions_m, weights, mean, cov)
    else:
        _weighted_moments(positions_m, weights, mean, cov)
    return mean, cov


@kernel
def _weighted_moments(
    positions_m: FloatArray, weights: FloatArray, mean: FloatArray, cov: FloatArray
) -> None:
    """One pass: sums of w x_a and w x_a x_b (b >= a) per marker, then
    Sigma = E[x x^T] - mu mu^T (positions are metres from the origin and spreads are >= 1e-6 m,
    far from float64 cancellation)."""
    n, markers = weights.shape
    d = positions_m.shape[2]
    first = np.zeros((markers, d))
    second = np.zeros((markers, d, d))
    for i in range(n):
        for m in range(markers):
            w = weights[i, m]
            for a in range(d):
                wa = w * positions_m[i, m, a]
                first[m, a] += wa
                for b in range(a, d):
                    second[m, a, b] += wa * positions_m[i, m, b]
    for m in range(markers):
        for a in range(d):
            mean[m, a] = first[m, a]
        for a in range(d):
            for b in range(a, d):
                cov[m, a, b] = cov[m, b, a] = second[m, a, b] - first[m, a] * first[m, b]


@kernel
def _weighted_moments_3d(
    positions_m: FloatArray, weights: FloatArray, mean: FloatArray, cov: FloatArray
) -> None:
    """``_weighted_moments`` for D = 3: the nine sums of each marker written out (the general
    loop over a dimension it does not know runs several times slower), particle by particle
    in the order the arrays lie in memory, the same sums in the same order. (Row by row rather
    than block of particles by block, marker by marker: one sequential stream through
    positions and weights, which at 50 000 particles come from beyond the cache: 20 % faster
    there.)"""
    n, markers = weights.shape
    sums = np.zeros((markers, 9))
    for i in range(n):
        for m in range(markers):
            w = weights[i, m]
            x, y, z = positions_m[i, m, 0], positions_m[i, m, 1], positions_m[i, m, 2]
            wx, wy, wz = w * x, w * y, w * z
            sums[m, 0] += wx
            sums[m, 1] += wy
            sums[m, 2] += wz
            sums[m, 3] += wx * x
            sums[m, 4] += wx * y
            sums[m, 5] += wx * z
            sums[m, 6] += wy * y
            sums[m, 7] += wy * z
            sums[m, 8] += wz * z
    for m in range(markers):
        s0, s1, s2 = sums[m, 0], sums[m, 1], sums[m, 2]
        mean[m, 0], mean[m, 1], mean[m, 2] = s0, s1, s2
        cov[m, 0, 0] = sums[m, 3] - s0 * s0
        cov[m, 0, 1] = cov[m, 1, 0] = sums[m, 4] - s0 * s1
        cov[m, 0, 2] = cov[m, 2, 0] = sums[m, 5] - s0 * s2
        cov[m, 1, 1] = sums[m, 6] - s1 * s1
        cov[m, 1, 2] = cov[m, 2, 1] = sums[m, 7] - s1 * s2
        cov[m, 2, 2] = sums[m, 8] - s2 * s2


@dataclass
class OutputBuffers:
    """Per-frame outputs for all M markers, filled column by column by the clouds."""

    estimates_m: FloatArray
    covariances_m2: FloatArray
    ess: FloatArray
    resampled: BoolArray
    degenerate: BoolArray

    @classmethod
    def allocate(cls, frames: int, markers: int, dimension: int) -> OutputBuffers:
        """Buffers for ``frames`` frames of ``markers`` markers in ``dimension`` D."""
        return cls(
            estimates_m=np.empty((frames, markers, dimension)),
            covariances_m2=np.empty((frames, markers, dimension, dimension)),
            ess=np.empty((frames, markers)),
            resampled=np.zeros((frames, markers), dtype=bool),
            degenerate=np.zeros((frames, markers), dtype=bool),
        )

    def collect(
        self,
        frame: int,
        columns: NDArray[np.intp],
        positions_m: FloatArray,
        weights: FloatArray,
        ess: FloatArray,
        resampled: BoolArray,
        degenerate: BoolArray,
    ) -> None:
        """Frame ``frame``'s outputs of the markers ``columns``: the moments of the weighted
        cloud (positions ``(N, M', D)``, normalised weights ``(N, M')``), its ESS ``(M',)``, and
        the flags ``(M',)``."""
        self.estimates_m[frame, columns], self.covariances_m2[frame, columns] = weighted_moments(
            positions_m, weights
        )
        self.ess[frame, columns] = ess
        self.resampled[frame, columns] = resampled
        self.degenerate[frame, columns] = degenerate

    def output(self) -> FilterOutput:
        return FilterOutput(
            self.estimates_m, self.covariances_m2, self.ess, self.resampled, self.degenerate
        )


class HistoryCollector(Protocol):
    """Where a cloud's step saves what an offline smoother needs (``CloudHistory``), or not."""

    def save(self, frame: int, states: FloatArray, log_weights: FloatArray) -> None:
        """The filtered particles ``(N, K, D)`` and their normalised log-weights ``(N, K)``."""
        ...

    def save_ancestors(self, frame: int, ancestors: NDArray[np.intp]) -> None:
        """Particle i of frame + 1 propagates from particle ``ancestors[i, k]`` ``(N, K)``."""
        ...


@dataclass
class CloudHistory:
    """What the offline smoothers need of a cloud over all frames, stored compactly.

    states ``(T, N, K, D)`` float32: the filtered particles of frame k (after the update, before
    resampling); log_weights ``(T, N, K)`` float32: their normalised log-weights; parents
    ``(T, N, K)`` int32: particle i of frame k + 1 was propagated from particle
    ``parents[k, i]`` of frame k (the identity where the column did not resample). K columns are
    independent filters (markers, or the one pose of a rigid body). Only allocated when a
    smoother is requested: T N K (4 D + 8) bytes.
    """

    states: NDArray[np.float32]
    log_weights: NDArray[np.float32]
    parents: NDArray[np.int32]

    @classmethod
    def allocate(cls, frames: int, particles: int, columns: int, dim: int) -> CloudHistory:
        parents = np.empty((frames, particles, columns), dtype=np.int32)
        parents[:] = np.arange(particles, dtype=np.int32)[:, None]
        return cls(
            states=np.empty((frames, particles, columns, dim), dtype=np.float32),
            log_weights=np.empty((frames, particles, columns), dtype=np.float32),
            parents=parents,
        )

    @property
    def nbytes(self) -> int:
        """Memory held, in bytes."""
        return int(self.states.nbytes + self.log_weights.nbytes + self.parents.nbytes)

    def save(self, frame: int, states: FloatArray, log_weights: FloatArray) -> None:
        self.states[frame] = states
        self.log_weights[frame] = log_weights

    def save_ancestors(self, frame: int, ancestors: NDArray[np.intp]) -> None:
        self.parents[frame] = ancestors


class NoHistory:
    """The history of a run without a smoother: nothing is kept."""

    def save(self, frame: int, states: FloatArray, log_weights: FloatArray) -> None:
        return None

    def save_ancestors(self, frame: int, ancestors: NDArray[np.intp]) -> None:
        return None


NO_HISTORY = NoHistory()
