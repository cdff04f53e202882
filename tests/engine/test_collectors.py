"""The collectors a cloud's step hands its results to (``engine.filters.collectors``)."""

import numpy as np

from engine.filters import FilterHooks
from engine.filters.collectors import NO_HISTORY, OutputBuffers, weighted_moments
from engine.filters.particle import MarkerClouds, run_clouds
from tests.engine.test_reference import _problem


def _sis_clouds(seed: int) -> MarkerClouds:
    problem, spec, _ = _problem("seed-cube", 1)
    sis = spec.filter.model_copy(update={"method": "sis", "ess_threshold": 0.5})
    return MarkerClouds(problem, sis, np.random.default_rng(seed), sis.ess_threshold)


def test_recording_a_history_changes_no_number_and_keeps_the_genealogy():
    problem, _, _ = _problem("seed-cube", 1)
    plain, recorded = _sis_clouds(3), _sis_clouds(3)
    assert plain.history is NO_HISTORY
    history = recorded.record_history(problem.shape[0])
    without = run_clouds([plain], problem, FilterHooks())
    with_history = run_clouds([recorded], problem, FilterHooks())
    for field in ("estimates_m", "covariances_m2", "ess", "resampled", "degenerate"):
        assert np.array_equal(getattr(without, field), getattr(with_history, field)), field
    assert plain.rng.bit_generator.state == recorded.rng.bit_generator.state
    # SIS resamples some frames only: the parents are the identity exactly where it did not.
    resampled = with_history.resampled
    assert resampled.any() and not resampled.all()
    identity = history.parents == np.arange(history.parents.shape[1])[None, :, None]
    assert identity.all(axis=1)[~resampled].all()
    assert not identity.all(axis=1)[resampled].any()
    # The recorded weighted cloud of a frame gives back that frame's estimate.
    k = problem.shape[0] - 1
    weights = np.exp(history.log_weights[k].astype(float))
    mean, _ = weighted_moments(history.states[k, ..., :2].astype(float), weights / weights.sum(0))
    np.testing.assert_allclose(mean, with_history.estimates_m[k], atol=1e-5)  # float32 history


def test_collect_fills_only_the_given_markers_columns():
    out = OutputBuffers.allocate(frames=2, markers=4, dimension=2)
    out.ess[:] = -1.0
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(50, 2, 2))
    weights = np.full((50, 2), 1 / 50)
    columns = np.array([1, 3])
    ess = np.array([50.0, 49.0])
    out.collect(
        1, columns, positions, weights, ess, np.array([True, False]), np.array([False, True])
    )
    np.testing.assert_allclose(out.estimates_m[1, columns], positions.mean(axis=0), rtol=1e-12)
    assert np.array_equal(out.ess[1], [-1.0, 50.0, -1.0, 49.0]) and (out.ess[0] == -1.0).all()
    assert out.resampled[1].tolist() == [False, True, False, False]
    assert out.degenerate[1].tolist() == [False, False, False, True]


def test_weighted_moments_take_the_dimension_from_the_cloud():
    """A 3-D cloud (the dimension is the positions' last axis, not 2): numpy's weighted mean
    and covariance, and a 3-D output buffer holds them."""
    rng = np.random.default_rng(5)
    positions = rng.normal(0.0, 0.2, (400, 2, 3)) + np.array([1.0, -2.0, 0.5])
    weights = rng.random((400, 2))
    weights /= weights.sum(axis=0)
    mean, cov = weighted_moments(positions, weights)
    assert mean.shape == (2, 3) and cov.shape == (2, 3, 3)
    for m in range(2):
        np.testing.assert_allclose(mean[m], weights[:, m] @ positions[:, m], rtol=1e-12)
        expected = np.cov(positions[:, m].T, aweights=weights[:, m], bias=True)
        np.testing.assert_allclose(cov[m], expected, rtol=1e-9, atol=1e-12)
    out = OutputBuffers.allocate(frames=1, markers=2, dimension=3)
    assert out.estimates_m.shape == (1, 2, 3) and out.covariances_m2.shape == (1, 2, 3, 3)
