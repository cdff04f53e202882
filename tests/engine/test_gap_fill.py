"""Spline gap filling: exact on cubic trajectories, equal to an independent not-a-knot B-spline
interpolant elsewhere, never extrapolated, gap limit honoured."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

from engine.gap_fill import spline_fill


def cubic_trajectories(frames: int, markers: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(frames, dtype=float)[:, None, None] / frames
    coefficients = rng.normal(size=(4, markers, 3))
    return sum(coefficients[k] * t**k for k in range(4))  # (T, M, 3)


def test_a_cubic_trajectory_is_refilled_exactly_and_edges_stay_nan() -> None:
    rng = np.random.default_rng(30)
    truth = cubic_trajectories(80, 3, rng)
    holes = truth.copy()
    holes[:5, 0] = np.nan  # leading: stays
    holes[20:31, 0] = np.nan
    holes[50, 0] = np.nan
    holes[70:, 1] = np.nan  # trailing: stays
    holes[10:40, 1] = np.nan
    holes[33, 2, 1] = np.nan  # one coordinate missing: the frame is a gap
    filled, mask = spline_fill(holes)
    interior = np.zeros((80, 3), dtype=bool)
    interior[20:31, 0] = interior[50, 0] = interior[10:40, 1] = interior[33, 2] = True
    np.testing.assert_array_equal(mask, interior)
    np.testing.assert_allclose(filled[interior], truth[interior], atol=1e-9)
    assert np.isnan(filled[:5, 0]).all() and np.isnan(filled[70:, 1]).all()
    sampled = np.isfinite(holes).all(axis=-1)
    np.testing.assert_array_equal(filled[sampled], holes[sampled])  # bit for bit


def test_the_fill_is_the_not_a_knot_interpolating_spline() -> None:
    rng = np.random.default_rng(31)
    frames = 120
    t = np.arange(frames, dtype=float)
    truth = np.stack([np.sin(t / 7.0), np.cos(t / 11.0), 0.01 * t], axis=-1)[:, None, :]
    truth = truth + rng.normal(size=truth.shape) * 0.01
    holes = truth.copy()
    gone = rng.random(frames) < 0.3
    gone[[0, -1]] = False
    holes[gone] = np.nan
    filled, mask = spline_fill(holes)
    np.testing.assert_array_equal(mask[:, 0], gone)
    kept = np.flatnonzero(~gone)
    oracle = make_interp_spline(kept, truth[kept, 0], k=3)(np.flatnonzero(gone))
    np.testing.assert_allclose(filled[gone, 0], oracle, atol=1e-10)


def test_gaps_longer_than_the_limit_stay_nan() -> None:
    rng = np.random.default_rng(32)
    truth = cubic_trajectories(60, 1, rng)
    holes = truth.copy()
    holes[10:13] = np.nan  # 3 frames
    holes[30:38] = np.nan  # 8 frames
    holes[45:50] = np.nan  # 5 frames: exactly the limit
    filled, mask = spline_fill(holes, max_gap_frames=5)
    assert mask[10:13].all() and mask[45:50].all() and not mask[30:38].any()
    assert np.isnan(filled[30:38]).all()
    np.testing.assert_allclose(filled[10:13], truth[10:13], atol=1e-9)
    assert not spline_fill(holes, max_gap_frames=0)[1].any()
    with pytest.raises(ValueError, match="max_gap_frames"):
        spline_fill(holes, max_gap_frames=-1)


def test_markers_with_fewer_than_two_samples_are_left_alone() -> None:
    positions = np.full((10, 2, 3), np.nan)
    positions[4, 0] = 1.0
    filled, mask = spline_fill(positions)
    assert not mask.any()
    np.testing.assert_array_equal(filled, positions)
