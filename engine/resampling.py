"""Resampling schemes, vectorised over independent filters (one per marker column).

Each scheme maps normalised weights ``(N, M)`` (every column sums to 1) and a Generator to
ancestor indices ``(N, M)``: column m of the result indexes particles of column m. All are
unbiased: E[number of copies of particle i] = N w_i. Residual, stratified and systematic have
lower variance than multinomial (Douc, Cappé & Moulines 2005).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel

IntArray = NDArray[np.intp]
FloatArray = NDArray[np.float64]
Resampler = Callable[[FloatArray, np.random.Generator], IntArray]


def inverse_cdf(weights: FloatArray, uniforms: FloatArray) -> IntArray:
    """Indices i with C_{i-1} <= u < C_i for each column, C the cumulative weights.

    ``weights`` ``(N, M)``, ``uniforms`` ``(K, M)`` in [0, 1); returns ``(K, M)``. Uniforms
    sorted along axis 0 (every scheme here but residual) are merged with C in O(N + K) per
    column; others are bisected, O(K log N).
    """
    weights = np.ascontiguousarray(weights, dtype=float)
    uniforms = np.ascontiguousarray(uniforms, dtype=float)
    if uniforms.shape[0] == 0:
        return np.empty(uniforms.shape, dtype=np.intp)
    if _columns_sorted(uniforms):
        return _inverse_cdf_sorted(weights, uniforms)
    out = np.empty(uniforms.shape, dtype=np.intp)
    _bisect(_cumulative_weights(weights), uniforms, out)
    return out


def _inverse_cdf_sorted(weights: FloatArray, uniforms: FloatArray) -> IntArray:
    """``inverse_cdf`` of uniforms sorted along axis 0 (the schemes that draw them sorted:
    the check is skipped), by the merge."""
    weights = np.ascontiguousarray(weights, dtype=float)
    uniforms = np.ascontiguousarray(uniforms, dtype=float)
    out = np.empty((uniforms.shape[0] + 1, uniforms.shape[1]), dtype=np.intp)
    if uniforms.shape[0] > 0:
        _merge_sorted(weights, uniforms, out)
    return out[:-1]


@kernel
def _cumulative_weights(weights: FloatArray) -> FloatArray:
    """C ``(N, M)``, C_i = w_0 + ... + w_i, with C_{N-1} = inf: round-off must not leave the
    last bin short of 1."""
    n, m = weights.shape
    cumulative = np.empty((n, m))
    running = np.zeros(m)
    for i in range(n):
        for j in range(m):
            running[j] += weights[i, j]
            cumulative[i, j] = running[j]
    cumulative[n - 1] = math.inf
    return cumulative


@kernel
def _columns_sorted(values: FloatArray) -> bool:
    """Whether every column of ``(K, M)`` values is non-decreasing."""
    for i in range(1, values.shape[0]):
        for j in range(values.shape[1]):
            if values[i, j] < values[i - 1, j]:
                return False
    return True


@kernel
def _merge_sorted(weights: FloatArray, uniforms: FloatArray, out: IntArray) -> None:
    """Merge each column's sorted uniforms with its cumulative weights C (as
    ``_cumulative_weights``: C_{i+1} = C_i + w_{i+1}, summed here as the walk reaches bin
    i + 1, the same additions in the same order, and C_{N-1} = inf): an event either answers
    uniform r with bin i (u_r < C_i, then r + 1) or moves to the next bin (then i + 1).
    Written without branches, and all columns advanced in lockstep, so that the processor
    overlaps the columns' independent event chains: K + N - 1 events finish every column.
    ``out`` has K + 1 rows; the last takes the writes of finished columns. No C array: at
    50 000 particles it is one more pass through memory."""
    n, m = weights.shape
    k = uniforms.shape[0]
    row = np.zeros(m, dtype=np.intp)
    bin_ = np.zeros(m, dtype=np.intp)
    edge = np.full(m, math.inf)  # C_i of each column's bin i
    if n > 1:
        edge[:] = weights[0]
    for _ in range(k + n - 1):
        for j in range(m):
            r, i = row[j], bin_[j]
            answered = (uniforms[min(r, k - 1), j] < edge[j]) & (r < k)
            out[r, j] = i
            row[j] = r + answered
            following = min(i + 1, n - 1)
            moved = math.inf if following == n - 1 else edge[j] + weights[following, j]
            edge[j] = edge[j] if answered else moved
            bin_[j] = i if answered else following


@kernel
def _bisect(cumulative: FloatArray, uniforms: FloatArray, out: IntArray) -> None:
    """out[r, j] = the first i with C_ij > u_rj, by bisection."""
    n, m = cumulative.shape
    for r in range(uniforms.shape[0]):
        for j in range(m):
            u = uniforms[r, j]
            lo, hi = 0, n - 1
            while lo < hi:
                mid = (lo + hi) // 2
                if cumulative[mid, j] > u:
                    hi = mid
                else:
                    lo = mid + 1
            out[r, j] = lo


def multinomial(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """N i.i.d. draws from the weights (the thesis' algorithm 10).

    Sorted uniforms come from normalised cumulative sums of N + 1 exponentials (O(N), no sort).
    """
    n, m = weights.shape
    return _inverse_cdf_sorted(weights, exponential_spacings(n, m, rng))


def exponential_spacings(n: int, m: int, rng: np.random.Generator) -> FloatArray:
    """``(N, M)`` uniforms, each column an i.i.d. uniform sample in increasing order.

    With E_1..E_{N+1} i.i.d. exponential and S_i their partial sums, (S_1, ..., S_N) / S_{N+1}
    are the order statistics of N uniforms. The exponentials are drawn as
    ``rng.standard_exponential((N + 1, M))`` would draw them.
    """
    out = np.empty((n, m))
    _exponential_spacings(out, rng)
    return out


@kernel
def _exponential_spacings(out: FloatArray, rng: np.random.Generator) -> None:
    n, m = out.shape
    totals = np.zeros(m)
    for i in range(n):
        for j in range(m):
            totals[j] += rng.standard_exponential()
            out[i, j] = totals[j]
    for j in range(m):
        totals[j] += rng.standard_exponential()
    for i in range(n):
        for j in range(m):
            out[i, j] /= totals[j]


def stratified(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform in each stratum [i/N, (i+1)/N)."""
    n, m = weights.shape
    uniforms = (np.arange(n)[:, None] + rng.random((n, m))) / n
    return _inverse_cdf_sorted(weights, uniforms)


def systematic(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform shared by every stratum: u_i = (i + U) / N."""
    n, m = weights.shape
    uniforms = (np.arange(n)[:, None] + rng.random(m)) / n
    return _inverse_cdf_sorted(weights, uniforms)


def residual(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """floor(N w_i) deterministic copies, then multinomial draws on the residual weights.

    Column m gets R_m = N - sum_i floor(N w_i) residual draws, from the normalised
    N w_i - floor(N w_i) (uniform when those are all zero), by sorted uniforms as in
    ``multinomial``; the exponentials are drawn column after column.
    """
    out = np.empty(weights.shape, dtype=np.intp)
    _residual(np.ascontiguousarray(weights, dtype=float), rng, out)
    return out


@kernel
def _residual(weights: FloatArray, rng: np.random.Generator, out: IntArray) -> None:
    n, m = weights.shape
    rest = np.empty(n)
    spacings = np.empty(n + 1)
    for j in range(m):
        filled = 0
        for i in range(n):
            scaled = n * weights[i, j]
            copies = min(math.floor(scaled), n - filled)
            rest[i] = scaled - copies
            for _ in range(copies):
                out[filled, j] = i
                filled += 1
        draws = n - filled
        if draws == 0:
            continue
        total_rest = 0.0
        for i in range(n):
            total_rest += rest[i]
        if not total_rest > 0.0:
            rest[:] = 1.0
            total_rest = float(n)
        running = 0.0
        for r in range(draws + 1):
            running += rng.standard_exponential()
            spacings[r] = running
        i, cumulative = 0, rest[0]
        for r in range(draws):  # merge u_r = S_r / S_{R+1} with C_i = sum_{l<=i} rest_l
            u = spacings[r] / spacings[draws] * total_rest
            while u >= cumulative and i < n - 1:
                i += 1
                cumulative += rest[i]
            out[filled + r, j] = i


RESAMPLERS: dict[str, Resampler] = {
    "multinomial": multinomial,
    "residual": residual,
    "stratified": stratified,
    "systematic": systematic,
}
