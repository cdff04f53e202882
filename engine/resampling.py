"""Resampling schemes, vectorised over independent filters (one per marker column).

Each scheme maps normalised weights ``(N, M)`` (every column sums to 1) and a Generator to
ancestor indices ``(N, M)``: column m of the result indexes particles of column m. All are
unbiased: E[number of copies of particle i] = N w_i. Residual, stratified and systematic have
lower variance than multinomial (Douc, Cappé & Moulines 2005).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.intp]
FloatArray = NDArray[np.float64]
Resampler = Callable[[FloatArray, np.random.Generator], IntArray]


def inverse_cdf(weights: FloatArray, sorted_uniforms: FloatArray) -> IntArray:
    """Indices i with C_{i-1} <= u < C_i for each column, C the cumulative weights.

    Both arguments are ``(N, M)`` / ``(K, M)``; uniforms sorted along axis 0 are not required
    for correctness but keep the search cache-friendly. One ``searchsorted`` serves every
    column: column m is shifted by m so that the flattened cumulative sums stay sorted.
    """
    n, m = weights.shape
    cumulative = np.cumsum(weights, axis=0)
    cumulative[-1] = 1.0  # guard against round-off leaving the last bin short of 1
    shift = np.arange(m, dtype=float)
    flat_cdf = (cumulative + shift).T.ravel()
    flat_u = (sorted_uniforms + shift).T.ravel()
    flat_index = np.searchsorted(flat_cdf, flat_u, side="right")
    index = flat_index.reshape(m, -1).T - np.arange(m) * n
    return np.minimum(index, n - 1)


def multinomial(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """N i.i.d. draws from the weights (the thesis' algorithm 10).

    Sorted uniforms come from normalised cumulative sums of N + 1 exponentials (O(N), no sort).
    """
    n, m = weights.shape
    spacings = np.cumsum(rng.exponential(size=(n + 1, m)), axis=0)
    uniforms = spacings[:-1] / spacings[-1]
    return inverse_cdf(weights, uniforms)


def stratified(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform in each stratum [i/N, (i+1)/N)."""
    n, m = weights.shape
    uniforms = (np.arange(n)[:, None] + rng.random((n, m))) / n
    return inverse_cdf(weights, uniforms)


def systematic(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform shared by every stratum: u_i = (i + U) / N."""
    n, m = weights.shape
    uniforms = (np.arange(n)[:, None] + rng.random(m)) / n
    return inverse_cdf(weights, uniforms)


def residual(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """floor(N w_i) deterministic copies, then multinomial draws on the residual weights."""
    n, m = weights.shape
    scaled = n * weights
    copies = np.floor(scaled).astype(np.intp)
    deterministic = copies.sum(axis=0)  # (M,)
    remaining = n - deterministic
    residual_weights = scaled - copies
    totals = residual_weights.sum(axis=0)
    safe = np.where(totals > 0, totals, 1.0)
    residual_weights = np.where(totals > 0, residual_weights / safe, 1.0 / n)
    # i.i.d. residual draws (unsorted, so that any prefix of a column is a valid sample).
    draws = inverse_cdf(residual_weights, rng.random((n, m)))
    out = np.empty((m, n), dtype=np.intp)
    position = np.arange(n)[None, :]
    fixed = position < deterministic[:, None]
    ancestors = np.broadcast_to(np.arange(n)[None, :], (m, n))
    out[fixed] = np.repeat(ancestors.ravel(), copies.T.ravel())
    out[~fixed] = draws.T[position < remaining[:, None]]
    return out.T


RESAMPLERS: dict[str, Resampler] = {
    "multinomial": multinomial,
    "residual": residual,
    "stratified": stratified,
    "systematic": systematic,
}
