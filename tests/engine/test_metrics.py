"""Metrics on hand-made arrays."""

import numpy as np
import pytest

from engine.metrics import (
    CloudSampler,
    PosteriorMass,
    cameras_not_seeing,
    error_series_mm,
    hypothesis_violations,
    marker_statistics,
)


def test_error_series_and_statistics():
    truth = np.zeros((4, 2, 2))
    estimates = np.zeros((4, 2, 2))
    estimates[:, 0, 0] = [0.03, 0.04, 0.2, 0.05]  # metres -> 30, 40, 200, 50 mm
    truth[3, 1] = np.nan  # marker 2 has no truth at frame 3
    errors = error_series_mm(estimates, truth)
    np.testing.assert_allclose(errors[:, 0], [30, 40, 200, 50])
    assert np.isnan(errors[3, 1])
    rows = marker_statistics(errors, [50.0, 100.0])
    m1, m2 = rows
    assert m1["mean_error_mm"] == pytest.approx(80.0)
    assert m1["std_error_mm"] == pytest.approx(np.std([30, 40, 200, 50]))
    assert m1["max_error_mm"] == pytest.approx(200.0)
    assert m1["rmse_mm"] == pytest.approx(np.sqrt((900 + 1600 + 40000 + 2500) / 4))
    assert m1["p_within_50mm"] == pytest.approx(0.75)
    assert m1["p_within_100mm"] == pytest.approx(0.75)
    assert m2["frames_evaluated"] == 3 and m2["mean_error_mm"] == 0.0


def test_marker_without_any_truth_gets_none():
    rows = marker_statistics(np.full((3, 1), np.nan), [100.0])
    assert rows[0]["mean_error_mm"] is None and rows[0]["p_within_100mm"] is None


def test_posterior_mass_within_radius():
    truth = np.array([[[0.0, 0.0]], [[np.nan, np.nan]]])  # T=2, M=1
    mass = PosteriorMass(truth, [100.0, 1000.0])
    positions = np.array([[[0.05, 0.0]], [[0.5, 0.0]], [[2.0, 0.0]]])  # N=3
    weights = np.array([[0.2], [0.3], [0.5]])
    mass(0, positions, weights)
    mass(1, positions, weights)
    np.testing.assert_allclose(mass.mass[:, 0, 0], [0.2, 0.5])
    assert np.isnan(mass.mass[:, 1, 0]).all()
    np.testing.assert_allclose(mass.marker_means()[:, 0], [0.2, 0.5])


def test_posterior_mass_is_a_probability_whatever_the_rounding():
    # 21 weights of 1/21 sum to 1.0000000000000004 in floating point: the mass stays <= 1
    weights = np.full((21, 1), 1.0 / 21)
    total = 0.0
    for w in weights[:, 0]:
        total += w
    assert total > 1.0  # the rounding the clip is for
    truth = np.zeros((1, 1, 2))
    mass = PosteriorMass(truth, [100.0])
    mass(0, np.zeros((21, 1, 2)), weights)
    assert mass.mass[0, 0, 0] == 1.0
    assert mass.marker_means()[0, 0] == 1.0


def test_posterior_mass_counts_every_coordinate_in_3d():
    # a particle 0.5 m above the truth is not within 100 mm of it (z counts too)
    truth = np.zeros((1, 1, 3))
    mass = PosteriorMass(truth, [100.0])
    positions = np.array([[[0.0, 0.0, 0.5]], [[0.01, 0.0, 0.02]]])  # N=2, M=1, D=3
    mass(0, positions, np.array([[0.25], [0.75]]))
    np.testing.assert_allclose(mass.mass[0, 0, 0], 0.75)


def test_cloud_sampler_is_bounded_and_follows_weights():
    sampler = CloudSampler(frames=1000, every=1, particles=10, max_frames=50)
    assert sampler.frames.size == 50
    positions = np.arange(4.0)[:, None, None] * np.ones((4, 2, 2))
    weights = np.array([[0.0, 0.25], [0.0, 0.25], [1.0, 0.25], [0.0, 0.25]])
    sampler(int(sampler.frames[3]), positions, weights)
    assert sampler.cloud_m is not None and sampler.cloud_m.shape == (50, 10, 2, 2)
    assert np.all(sampler.cloud_m[3, :, 0] == 2.0)  # all mass on particle 2
    assert sorted(set(sampler.cloud_m[3, :, 1, 0])) == [0.0, 1.0, 2.0, 3.0]


def test_chronogram_and_hypothesis():
    visible = np.ones((3, 2, 4), dtype=bool)
    visible[1, 0, :3] = False  # marker 1 seen by 1 camera at frame 1
    visible[2, 1, :] = False  # marker 2 seen by none at frame 2
    np.testing.assert_array_equal(cameras_not_seeing(visible), [[0, 0], [3, 0], [0, 4]])
    evaluated = np.ones((3, 2), dtype=bool)
    assert hypothesis_violations(visible, evaluated) == [1, 2]
    evaluated[2, 1] = False  # no truth there: not counted
    assert hypothesis_violations(visible, evaluated) == [1]
