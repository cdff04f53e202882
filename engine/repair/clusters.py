"""Rigid clusters of markers, found from the constancy of their pairwise distances.

Markers on one rigid body keep their distances, ``d_ij(t) = |x_i(t) - x_j(t)|`` constant; on
skin and soft tissue they drift by millimetres. The *spread* of a pair is the robust std of
``d_ij`` over the frames where both are visible, ``1.4826 * median |d_ij - median d_ij|`` (a
mislabelled frame or a ghost marker does not inflate it); ``detect_clusters`` groups markers
by complete-linkage hierarchical clustering of the spreads (``scipy.cluster.hierarchy``), so
that every pair inside a cluster has a spread at most ``max_spread_m``, and keeps the groups of
at least ``min_size``. ``cluster_rigidity`` reports how rigid given clusters are (max and mean
pair spread, and the plain std of the distances: what a rigid fill relies on).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from engine.geometry import FloatArray

MIN_FRAMES_TOGETHER = 10
MAD_TO_STD = 1.4826
MAX_FRAMES = 2000  # frames (evenly spaced) the spreads are computed over


@dataclass(frozen=True)
class Cluster:
    """Markers (indices) moving together, and how rigidly: the largest and mean robust spread
    of their pairwise distances, and the largest plain std (metres)."""

    markers: tuple[int, ...]
    max_spread_m: float
    mean_spread_m: float
    max_distance_std_m: float


def pairwise_spread(positions_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(M, M)`` robust spread and plain std of every pair's distance (module docstring), over
    at most ``MAX_FRAMES`` evenly spaced frames; inf for a pair seen together in fewer than
    ``MIN_FRAMES_TOGETHER`` of them, 0 on the diagonal."""
    frames, markers = positions_m.shape[:2]
    if frames > MAX_FRAMES:  # memory: T x pairs; the spread of a subsample is as telling
        positions_m = positions_m[np.linspace(0, frames - 1, MAX_FRAMES).round().astype(int)]
    i, j = np.triu_indices(markers, k=1)
    d = np.linalg.norm(positions_m[:, i] - positions_m[:, j], axis=-1)  # (T, pairs)
    count = np.isfinite(d).sum(axis=0)
    pair_spread, pair_std = np.empty(d.shape[1]), np.empty(d.shape[1])
    full = count == len(d)  # np.median is much faster than np.nanmedian: only where needed
    for cols, median_of, std_of in ((full, np.median, np.std), (~full, np.nanmedian, np.nanstd)):
        if not cols.any():
            continue
        with warnings.catch_warnings():  # all-NaN pairs: their spread is set below
            warnings.simplefilter("ignore", RuntimeWarning)
            part = d[:, cols]
            median = median_of(part, axis=0)
            pair_spread[cols] = MAD_TO_STD * median_of(np.abs(part - median), axis=0)
            pair_std[cols] = std_of(part, axis=0)
    few = count < MIN_FRAMES_TOGETHER
    pair_spread[few] = np.inf
    pair_std[few] = np.inf
    spread = np.zeros((markers, markers))
    std = np.zeros((markers, markers))
    spread[i, j] = spread[j, i] = pair_spread
    std[i, j] = std[j, i] = pair_std
    return spread, std


def cluster_rigidity(
    positions_m: FloatArray,
    clusters: Sequence[Sequence[int]],
    spreads: tuple[FloatArray, FloatArray] | None = None,
) -> list[Cluster]:
    """How rigid each of ``clusters`` is (``Cluster`` records, same order); ``spreads``: the
    ``pairwise_spread`` of ``positions_m`` when already computed."""
    spread, std = spreads or pairwise_spread(np.asarray(positions_m, dtype=float))
    out = []
    for members in clusters:
        idx = np.asarray(members, dtype=int)
        upper = np.triu_indices(len(idx), k=1)
        pair_spread = spread[np.ix_(idx, idx)][upper]
        pair_std = std[np.ix_(idx, idx)][upper]
        out.append(
            Cluster(
                markers=tuple(int(i) for i in idx),
                max_spread_m=float(pair_spread.max()) if pair_spread.size else 0.0,
                mean_spread_m=float(pair_spread.mean()) if pair_spread.size else 0.0,
                max_distance_std_m=float(pair_std.max()) if pair_std.size else 0.0,
            )
        )
    return out


def detect_clusters(
    positions_m: FloatArray, max_spread_m: float = 0.005, min_size: int = 3
) -> list[Cluster]:
    """Groups of at least ``min_size`` markers whose every pair has a distance spread of at
    most ``max_spread_m`` (module docstring), largest first."""
    positions = np.asarray(positions_m, dtype=float)
    markers = positions.shape[1]
    if markers < 2:
        return []
    spreads = pairwise_spread(positions)
    spread = spreads[0]
    finite_max = float(np.max(spread[np.isfinite(spread)], initial=0.0))
    dissimilarity = np.where(np.isfinite(spread), spread, 10 * finite_max + 1.0)
    dissimilarity = np.maximum(dissimilarity, dissimilarity.T)
    np.fill_diagonal(dissimilarity, 0.0)
    labels = fcluster(
        linkage(squareform(dissimilarity, checks=False), method="complete"),
        t=max_spread_m,
        criterion="distance",
    )
    groups = [np.flatnonzero(labels == k) for k in np.unique(labels)]
    groups = [g for g in groups if len(g) >= min_size]
    groups.sort(key=lambda g: (-len(g), int(g[0])))
    return cluster_rigidity(positions, [g.tolist() for g in groups], spreads)


def resolve_clusters(
    positions_m: FloatArray, clusters: Sequence[Sequence[int]] | None
) -> Sequence[Sequence[int]]:
    """The clusters a repair uses: ``clusters`` as given ([] for none), or, for None ("auto"),
    those ``detect_clusters`` finds."""
    if clusters is None:
        return [list(c.markers) for c in detect_clusters(positions_m)]
    return clusters
