"""Contract of every resampling scheme, parametrised over the registry."""

import numpy as np
import pytest

from engine.resampling import RESAMPLERS, exponential_spacings, inverse_cdf, multinomial

N, M = 50, 4


def _weights(rng):
    w = rng.gamma(0.5, size=(N, M))
    w[:, 3] = 0.0
    w[7, 3] = 1.0  # a degenerate column: all mass on one particle
    return w / w.sum(axis=0)


def _offspring(indices):
    return np.stack([np.bincount(indices[:, m], minlength=N) for m in range(indices.shape[1])], 1)


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_indices_shape_range_and_determinism(name):
    resample = RESAMPLERS[name]
    w = _weights(np.random.default_rng(1))
    a = resample(w, np.random.default_rng(5))
    b = resample(w, np.random.default_rng(5))
    assert a.shape == (N, M) and np.issubdtype(a.dtype, np.integer)
    assert a.min() >= 0 and a.max() < N
    assert np.array_equal(a, b)
    assert np.all(a[:, 3] == 7)  # the degenerate column copies its only particle
    assert np.all(w[a, np.arange(M)] > 0)  # never selects a zero-weight particle


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_unbiased_offspring_counts(name):
    """E[copies of i] = N w_i, within 5 standard errors over 3000 repetitions."""
    resample = RESAMPLERS[name]
    w = _weights(np.random.default_rng(2))
    rng = np.random.default_rng(3)
    reps = 3000
    counts = np.stack([_offspring(resample(w, rng)) for _ in range(reps)])
    mean = counts.mean(axis=0)
    stderr = counts.std(axis=0) / np.sqrt(reps) + 1e-3
    expected = N * w
    assert np.all(np.abs(mean - expected) <= 5 * stderr + 1e-9), name


@pytest.mark.parametrize("name", sorted(set(RESAMPLERS) - {"multinomial"}))
def test_variance_not_above_multinomial(name):
    w = _weights(np.random.default_rng(4))
    rng = np.random.default_rng(6)
    reps = 2000
    var = np.stack([_offspring(RESAMPLERS[name](w, rng)) for _ in range(reps)]).var(axis=0)
    var_multi = np.stack([_offspring(multinomial(w, rng)) for _ in range(reps)]).var(axis=0)
    # Theory: Var_multinomial = N w (1 - w); the others are below it for every particle.
    assert var.sum() < var_multi.sum()
    assert np.all(var <= N * w * (1 - w) * 1.15 + 0.02)


def test_multinomial_is_the_thesis_scheme():
    """Multinomial counts follow Binomial(N, w_i): variance N w (1 - w)."""
    w = _weights(np.random.default_rng(7))
    rng = np.random.default_rng(8)
    counts = np.stack([_offspring(multinomial(w, rng)) for _ in range(4000)])
    theory = N * w * (1 - w)
    big = theory > 0.5
    np.testing.assert_allclose(counts.var(axis=0)[big], theory[big], rtol=0.15)


@pytest.mark.parametrize("name", ["multinomial", "stratified", "systematic"])
def test_sorted_schemes_are_inverse_cdf_of_their_uniforms(name):
    """The schemes that draw sorted uniforms skip ``inverse_cdf``'s check and merge with the
    cumulative weights summed on the way: the indices of the checked path (bisection where
    the uniforms are not sorted) for their own uniforms, zero-weight and single-particle
    columns included."""
    w = _weights(np.random.default_rng(4))
    uniforms_of = {
        "multinomial": lambda n, m, rng: exponential_spacings(n, m, rng),
        "stratified": lambda n, m, rng: (np.arange(n)[:, None] + rng.random((n, m))) / n,
        "systematic": lambda n, m, rng: (np.arange(n)[:, None] + rng.random(m)) / n,
    }
    for weights in (w, np.ones((1, 3))):
        n, m = weights.shape
        got = RESAMPLERS[name](weights, np.random.default_rng(6))
        uniforms = uniforms_of[name](n, m, np.random.default_rng(6))
        np.testing.assert_array_equal(got, inverse_cdf(weights, uniforms))
        cumulative = np.cumsum(weights, axis=0)
        cumulative[-1] = np.inf
        oracle = np.stack(
            [np.searchsorted(cumulative[:, j], uniforms[:, j], side="right") for j in range(m)],
            axis=1,
        )
        np.testing.assert_array_equal(got, oracle)
