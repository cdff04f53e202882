"""The bootstrap particle filter in plain numpy: the thesis' algorithm 9 as it reads, one frame
of every marker's filter at a time. It is the oracle of the compiled path (``MarkerClouds`` in
``particle.py``, with the kernels of ``likelihood.py``, ``motion_models.py`` and
``resampling.py``), which ``tests/engine/test_reference.py`` runs against it end to end.

The model is the thesis' (random-walk motion, bearing-only cameras, multinomial resampling):

    x_k = x_{k-1} + sigma_w w_k,  w_k ~ N(0, I_2)
    log p(z_k | x_k) = -1/2 sum_c [wrap(z_c - atan2(y - y_c, x - x_c)) / sigma_c]^2

(an unobserved camera, NaN, contributes nothing). It draws from the Generator exactly what the
compiled path draws, in the same order: the prior ``standard_normal((N, M, 2))``; every frame
after the first the propagation's ``standard_normal((N, M, 2))``; every frame the resampling's
``standard_exponential((N + 1, M))``, whose normalised cumulative sums are the N sorted
uniforms (``resampling.multinomial``). So both paths follow the same particles, and they
differ only by rounding: the compiled arctangent (2e-13 rad from numpy's), fused
multiply-adds, and the order of the sums.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from engine.filters.base import FilterOutput, TrackingProblem
from engine.filters.particle import LOG_UNDERFLOW
from engine.geometry import BoolArray, FloatArray
from engine.spec import FilterSpec


class FrameEstimate(NamedTuple):
    """A frame's posterior per marker: mean ``(M, 2)``, covariance ``(M, 2, 2)``, ESS ``(M,)``,
    and whether every particle's likelihood underflowed ``(M,)``."""

    mean_m: FloatArray
    cov_m2: FloatArray
    ess: FloatArray
    degenerate: BoolArray


def bootstrap_step(
    particles_m: FloatArray,
    bearings_rad: FloatArray,
    problem: TrackingProblem,
    step_std_m: float,
    rng: np.random.Generator,
    propagate: bool,
) -> tuple[FloatArray, FrameEstimate]:
    """One frame of bootstrap SIR for every marker.

    particles_m ``(N, M, 2)`` (the previous frame's resampled particles, or the prior's draws
    when ``propagate`` is false), bearings_rad ``(M, C)``. Returns the resampled particles
    ``(N, M, 2)`` and the frame's estimate, taken from the weighted cloud before resampling.
    """
    n, markers, _ = particles_m.shape
    if propagate:  # 1. propose from the prior: x_k^i ~ p(x_k | x_{k-1}^i)
        particles_m = particles_m + step_std_m * rng.standard_normal(particles_m.shape)
    # 2. weight by the likelihood: w_k^i proportional to p(z_k | x_k^i)
    cameras_m, noise_std_rad = problem.sensor.positions_m, problem.sensor.noise_std
    offset = particles_m[:, :, None, :] - cameras_m  # (N, M, C, 2)
    predicted_rad = np.arctan2(offset[..., 1], offset[..., 0])
    innovation_rad = np.angle(np.exp(1j * (bearings_rad - predicted_rad)))  # wrap to (-pi, pi]
    log_w = np.nansum(-0.5 * (innovation_rad / noise_std_rad) ** 2, axis=2)  # (N, M)
    best = log_w.max(axis=0)
    w = np.exp(log_w - best)
    w /= w.sum(axis=0)
    # 3. estimate: the weighted cloud's mean, covariance and effective sample size
    mean_m = np.einsum("nm,nmd->md", w, particles_m)
    centred_m = particles_m - mean_m
    cov_m2 = np.einsum("nm,nmd,nme->mde", w, centred_m, centred_m)
    ess = 1.0 / np.sum(w**2, axis=0)
    # 4. resample (multinomial): N sorted uniforms u_(1) < ... < u_(N) per marker, and
    # ancestor a_i = the first j whose cumulative weight exceeds u_(i)
    spacings = np.cumsum(rng.standard_exponential((n + 1, markers)), axis=0)
    uniforms = spacings[:n] / spacings[n]
    cumulative = np.cumsum(w, axis=0)
    ancestors: NDArray[np.intp] = np.stack(
        [np.searchsorted(cumulative[:, m], uniforms[:, m], side="right") for m in range(markers)],
        axis=1,
    )
    ancestors = np.minimum(ancestors, n - 1)  # round-off can leave the last sum short of 1
    resampled_m = np.take_along_axis(particles_m, ancestors[..., None], axis=0)
    return resampled_m, FrameEstimate(mean_m, cov_m2, ess, best < LOG_UNDERFLOW)


def reference_bootstrap(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> FilterOutput:
    """Bootstrap SIR over all frames by ``bootstrap_step``: the estimates, covariances and ESS
    of ``engine.filters.particle.bootstrap`` for the same ``problem``, ``spec`` and Generator
    state (random-walk motion and multinomial resampling only: the thesis' filter)."""
    if spec.motion_model != "random_walk" or spec.resampling != "multinomial":
        raise ValueError("the reference filter is random_walk motion, multinomial resampling")
    frames, markers, _ = problem.shape
    particles_m = problem.prior_mean_m + spec.prior_std_m * rng.standard_normal(
        (spec.particles, markers, 2)
    )
    estimates_m = np.empty((frames, markers, 2))
    covariances_m2 = np.empty((frames, markers, 2, 2))
    ess = np.empty((frames, markers))
    degenerate = np.empty((frames, markers), dtype=bool)
    for k in range(frames):
        particles_m, frame = bootstrap_step(
            particles_m, problem.measured[k], problem, spec.process_noise_m, rng, k > 0
        )
        estimates_m[k], covariances_m2[k], ess[k], degenerate[k] = frame
    resampled = np.ones((frames, markers), dtype=bool)
    return FilterOutput(estimates_m, covariances_m2, ess, resampled, degenerate)
