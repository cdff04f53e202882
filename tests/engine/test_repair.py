"""engine.repair: every method on synthetic captures with a cut gap, against exact oracles
(a noiseless rigid body, a cubic, a translation), the registry's contract, the causes of what
stays missing, and rigid-cluster detection."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.repair import DEFAULT_METHOD, REPAIR_METHODS, RepairOptions
from engine.repair.baselines import kabsch
from engine.repair.clusters import cluster_rigidity, detect_clusters
from engine.repair.gaps import find_gaps, runs, visible
from engine.repair.result import CAUSES

FRAMES = 120


def rigid_capture(seed: int = 0, noise_m: float = 0.0, frames: int = FRAMES) -> np.ndarray:
    """Two rigid bodies of 4 markers each, turning and moving smoothly, ``(T, 8, 3)`` m."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 50.0
    out = []
    for body in range(2):
        shape = rng.normal(scale=0.08, size=(4, 3))
        rotvec = np.stack(
            [0.6 * np.sin(1.3 * t + body), 0.4 * np.cos(0.9 * t), 0.8 * np.sin(0.5 * t + 1)], -1
        )
        R = Rotation.from_rotvec(rotvec).as_matrix()  # (T, 3, 3)
        centre = np.stack([0.5 * t + body, 0.2 * np.sin(2 * t), 1.0 + 0.05 * np.cos(3 * t)], -1)
        out.append(np.einsum("tij,kj->tki", R, shape) + centre[:, None, :])
    positions = np.concatenate(out, axis=1)
    return positions + rng.normal(scale=noise_m, size=positions.shape) if noise_m else positions


CLUSTERS = [[0, 1, 2, 3], [4, 5, 6, 7]]


def cut(positions: np.ndarray, marker: int, start: int, stop: int) -> np.ndarray:
    out = positions.copy()
    out[start:stop, marker] = np.nan
    return out


def test_rigid_fill_is_exact_on_a_noiseless_rigid_body():
    truth = rigid_capture()
    result = REPAIR_METHODS["rigid"].repair(cut(truth, 1, 30, 70), 50.0, CLUSTERS, RepairOptions())
    assert result.filled[30:70, 1].all() and result.filled.sum() == 40
    np.testing.assert_allclose(result.positions_m[30:70, 1], truth[30:70, 1], atol=1e-9)


def test_rigid_fill_without_clusters_uses_the_steadiest_markers():
    truth = rigid_capture()
    options = RepairOptions(rigid_donors=3)
    result = REPAIR_METHODS["rigid"].repair(cut(truth, 5, 0, 50), 50.0, [], options)
    # an edge gap (no sample before): the body's three other markers carry it exactly
    np.testing.assert_allclose(result.positions_m[:50, 5], truth[:50, 5], atol=1e-9)


def test_kabsch_recovers_rotations_and_translations():
    rng = np.random.default_rng(3)
    reference = rng.normal(size=(5, 3))
    R = Rotation.random(7, random_state=4).as_matrix()
    p = rng.normal(size=(7, 3))
    current = np.einsum("fij,kj->fki", R, reference) + p[:, None, :]
    R_fit, p_fit = kabsch(reference, current)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(p_fit, p, atol=1e-12)
    assert np.allclose(np.linalg.det(R_fit), 1.0)


def test_spline_is_exact_on_a_cubic_and_linear_on_a_line():
    t = np.arange(FRAMES, dtype=float)
    cubic = np.stack([1e-6 * t**3 - 1e-4 * t**2 + 0.01 * t, 0.002 * t, 1e-6 * (t - 50) ** 3], -1)
    line = np.stack([0.01 * t, -0.02 * t + 1, 0.5 + 0 * t], -1)
    truth = np.stack([cubic, line], axis=1)
    holed = cut(cut(truth, 0, 40, 60), 1, 10, 90)
    spline = REPAIR_METHODS["spline"].repair(holed, 100.0, None, RepairOptions())
    np.testing.assert_allclose(spline.positions_m[40:60, 0], truth[40:60, 0], atol=1e-12)
    linear = REPAIR_METHODS["linear"].repair(holed, 100.0, None, RepairOptions())
    np.testing.assert_allclose(linear.positions_m[10:90, 1], truth[10:90, 1], atol=1e-12)
    assert not np.allclose(linear.positions_m[40:60, 0], truth[40:60, 0], atol=1e-6)


def test_pattern_is_exact_when_the_body_only_translates():
    rng = np.random.default_rng(1)
    t = np.arange(FRAMES) / 50.0
    path = np.stack([np.sin(t), np.cos(2 * t), 0.1 * t**2], -1)
    truth = path[:, None, :] + rng.normal(scale=0.1, size=(1, 3, 3))
    result = REPAIR_METHODS["pattern"].repair(cut(truth, 2, 20, 80), 50.0, None, RepairOptions())
    np.testing.assert_allclose(result.positions_m[20:80, 2], truth[20:80, 2], atol=1e-12)


@pytest.mark.parametrize("method", ["pca", "smoother", "rigid"])
def test_donor_methods_fill_a_noisy_rigid_set_within_a_few_mm(method):
    truth = rigid_capture(seed=2, noise_m=0.0005)
    holed = cut(truth, 2, 40, 80)
    result = REPAIR_METHODS[method].repair(holed, 50.0, CLUSTERS, RepairOptions())
    error = np.linalg.norm(result.positions_m[40:80, 2] - truth[40:80, 2], axis=-1)
    spline = REPAIR_METHODS["spline"].repair(holed, 50.0, None, RepairOptions())
    spline_error = np.linalg.norm(spline.positions_m[40:80, 2] - truth[40:80, 2], axis=-1)
    assert error.mean() < 0.003  # m
    assert error.mean() < 0.2 * spline_error.mean()


@pytest.mark.parametrize("name", sorted(REPAIR_METHODS))
def test_registry_contract(name):
    """Every method: shapes, measured samples bit for bit, fills only missing samples, the
    still-missing samples explained by disjoint causes, a marker never seen stays missing, the
    ``targets`` option fills only the gaps it names, std only where the method has one."""
    method = REPAIR_METHODS[name]
    assert method.name == name
    truth = rigid_capture(seed=5, noise_m=0.0003)
    holed = cut(cut(truth, 1, 30, 50), 6, 60, 75)
    holed[:, 7] = np.nan  # never seen
    holed[100:104] = np.nan  # out of the volume: no marker at all
    result = method.repair(holed, 50.0, CLUSTERS, RepairOptions())
    T, M = holed.shape[:2]
    assert result.method == name
    assert result.positions_m.shape == (T, M, 3)
    assert result.filled.shape == result.std_m.shape == (T, M)
    measured = visible(holed)
    assert np.array_equal(result.positions_m[measured], holed[measured])  # bit for bit
    assert not (result.filled & measured).any()
    assert np.isfinite(result.positions_m[result.filled]).all()
    assert np.array_equal(result.filled | measured, visible(result.positions_m))
    causes = result.still_missing_by_cause
    assert set(causes) == set(CAUSES)
    total = sum(c.astype(int) for c in causes.values())
    assert np.array_equal(total, result.still_missing.astype(int))  # disjoint, complete
    assert causes["never_seen"][:, 7].all() and not result.filled[:, 7].any()
    assert result.filled[30:50, 1].all() and result.filled[60:75, 6].all()
    if method.has_std:
        std = result.std_m[result.filled]
        assert np.isfinite(std).all() and (std > 0).all()
        assert (result.std_m[measured] == 0).all()
    else:
        assert np.isnan(result.std_m).all()
    counts = result.counts()
    assert counts["never_seen"][7] == T and sum(counts["filled"]) == int(result.filled.sum())
    only = np.zeros((T, M), dtype=bool)
    only[35, 1] = True
    one_gap = method.repair(holed, 50.0, CLUSTERS, RepairOptions(targets=only))
    assert one_gap.filled[30:50, 1].all() and one_gap.filled.sum() == 20


def test_default_method_is_the_smoother():
    assert DEFAULT_METHOD == "smoother" and REPAIR_METHODS[DEFAULT_METHOD].has_std


def test_out_of_volume_and_too_long_gaps_are_reported():
    truth = rigid_capture(seed=6, noise_m=0.0003)
    holed = truth.copy()
    holed[50:70] = np.nan  # every marker: out of the volume
    holed[:, 0][10:40] = np.nan
    result = REPAIR_METHODS["pca"].repair(holed, 50.0, None, RepairOptions(max_gap_frames=20))
    causes = result.still_missing_by_cause
    assert causes["out_of_volume"][50:70].all()
    assert causes["not_fillable"][10:40, 0].all()  # 30 frames > max_gap_frames


def test_gaps_and_runs():
    assert runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 3), (4, 5)]
    seen = np.ones((10, 2), dtype=bool)
    seen[:3, 0] = seen[5:7, 0] = seen[:, 1] = False
    gaps = find_gaps(seen)
    assert [(g.marker, g.start, g.stop, g.before, g.after) for g in gaps] == [
        (0, 0, 3, False, True),
        (0, 5, 7, True, True),
    ]


def test_detect_clusters_finds_the_rigid_bodies_and_their_rigidity():
    rng = np.random.default_rng(7)
    truth = rigid_capture(seed=7, noise_m=0.0002)
    loose = truth[:, :2] + rng.normal(scale=0.02, size=(FRAMES, 2, 3)).cumsum(axis=0) * 0.3
    positions = np.concatenate([truth, loose], axis=1)  # markers 8, 9 drift
    found = detect_clusters(positions, max_spread_m=0.005)
    assert sorted(c.markers for c in found) == [(0, 1, 2, 3), (4, 5, 6, 7)]
    assert all(c.max_spread_m < 0.002 for c in found)
    (loose_report,) = cluster_rigidity(positions, [[0, 8, 9]])
    assert loose_report.max_spread_m > 0.01


def test_clusters_none_means_found_automatically():
    truth = rigid_capture(seed=9, noise_m=0.0002)
    holed = cut(truth, 1, 30, 70)
    auto = REPAIR_METHODS["rigid"].repair(holed, 50.0, None, RepairOptions())
    given = REPAIR_METHODS["rigid"].repair(holed, 50.0, CLUSTERS, RepairOptions())
    np.testing.assert_array_equal(auto.positions_m, given.positions_m)
