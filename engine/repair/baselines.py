"""The gap fills motion-capture users know, each as its users know it.

- ``linear``: per marker and axis, the straight line between the samples around an interior
  gap (``numpy.interp``).
- ``spline``: the cubic spline through every sample of the marker (``engine.gap_fill``: scipy's
  not-a-knot ``CubicSpline``; a cubic trajectory is reproduced exactly).
- ``pattern`` (Vicon Nexus' pattern fill): the gap follows a donor marker's displacement,
  ``x(t) = d(t) + o(t)``, the donor being the visible marker whose distance to this one varies
  least, with the offset ``o`` blended linearly from its value at the frame before the gap to
  its value at the frame after (the *end ramp*, below).
- ``rigid`` (Nexus' rigid-body fill): the marker's position in the frame of at least 3 visible
  donors: the other members of its cluster (given or, for ``clusters=None``, found by
  ``engine.repair.clusters.detect_clusters``) when 3 or more are visible, else those visible
  completed up to ``rigid_donors`` with the markers whose distance to it varies least (only
  those for a marker in no cluster), averaged over the training frames; in the gap, each
  frame's Kabsch fit (least-squares rotation and translation, by SVD) of the donors' reference
  shape to their positions carries the marker: ``x(t) = R(t) a + p(t)``.
- ``pca`` (Gloersen & Federolf 2016, their ``PredictMissingMarkers``): over the training
  frames, the coordinates of the marker and its donors in a frame moving with the subject (the
  donors' mean subtracted frame by frame), each column centred and scaled to unit variance,
  then weighted: a donor by ``w_j = exp(-d_j^2 / (2 sigma^2))`` (``d_j`` its mean distance to
  the marker, sigma 200 mm), the marker itself by 0.02. PCA of that matrix ``N`` (components
  ``V``) and of the same with the marker's columns zeroed (``N0``, components ``V0``), each
  keeping the components whose singular values sum to 99 %; a gap frame ``m0`` (the marker
  zeroed) is reconstructed as ``m0 V0 (V^T V0) V^T`` (Federolf 2013's equation 1), and the
  marker's columns, unscaled, are the fill.

Every fill from donors ends with the **end ramp**: the fill's error at the measured frames
around the gap, ``e_b`` before and ``e_a`` after, is removed with the linear blend
``x(t) - ((1 - a) e_b + a e_a)``, ``a = (t - t_b) / (t_a - t_b)`` (one end only: that end's
error, constant), so that the filled segment meets the measured samples.
Gaps are filled per donor segment (``engine.repair.gaps``); none of these gives an
uncertainty (``std_m`` is NaN).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.linalg import eigh

from engine.gap_fill import spline_fill
from engine.geometry import BoolArray, FloatArray
from engine.repair.clusters import resolve_clusters
from engine.repair.gaps import (
    Gap,
    IntArray,
    distance_spread_m,
    donor_segments,
    find_gaps,
    training_frames,
    visible,
)
from engine.repair.result import RepairOptions, RepairResult, missing_causes

Clusters = Sequence[Sequence[int]] | None
# (positions (T, M, 3), marker, donors, training mask (T,), frames to predict) -> (F, 3)
Predictor = Callable[[FloatArray, int, IntArray, BoolArray, IntArray], FloatArray]

PCA_VARIANCE_KEPT = 0.99  # of the summed singular values (Gloersen & Federolf's MinCumSV)
MAX_REFERENCE_FRAMES = 1000  # training frames a rigid reference shape is averaged over
PCA_MISSING_WEIGHT = 0.02  # the weight of the missing marker's own columns (theirs)


def _result(
    method: str, original: FloatArray, repaired: FloatArray, filled: BoolArray
) -> RepairResult:
    frames, markers = filled.shape
    return RepairResult(
        method=method,
        positions_m=repaired,
        filled=filled,
        std_m=np.full((frames, markers), np.nan),
        still_missing_by_cause=missing_causes(original, repaired),
    )


def _long(gap: Gap, options: RepairOptions) -> bool:
    return options.max_gap_frames is not None and gap.stop - gap.start > options.max_gap_frames


def linear(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Straight lines across interior gaps (module docstring)."""
    positions = np.asarray(positions_m, dtype=float)
    out = positions.copy()
    seen = visible(positions)
    filled = np.zeros(seen.shape, dtype=bool)
    for gap in find_gaps(seen, options.targets):
        if not (gap.before and gap.after) or _long(gap, options):
            continue
        a, b = gap.start - 1, gap.stop
        frames = gap.frames
        for k in range(3):
            out[frames, gap.marker, k] = np.interp(frames, [a, b], positions[[a, b], gap.marker, k])
        filled[frames, gap.marker] = True
    return _result("linear", positions, out, filled)


def spline(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Cubic spline through each marker's samples (``engine.gap_fill.spline_fill``)."""
    positions = np.asarray(positions_m, dtype=float)
    out, filled = spline_fill(positions, options.max_gap_frames)
    if options.targets is not None:
        keep = np.zeros_like(filled)
        for gap in find_gaps(visible(positions), options.targets):
            keep[gap.start : gap.stop, gap.marker] = True
        filled &= keep
        out = np.where(filled[..., None], out, positions)
    return _result("spline", positions, out, filled)


def end_ramp(
    positions_m: FloatArray,
    marker: int,
    start: int,
    stop: int,
    predict: Callable[[IntArray], FloatArray],
) -> FloatArray:
    """The fill ``predict(frames)`` of frames ``[start, stop)`` with the end ramp of the module
    docstring, anchored at the measured frames ``start - 1`` and ``stop`` where there are."""
    frames = np.arange(start, stop)
    anchors = [
        t
        for t in (start - 1, stop)
        if 0 <= t < len(positions_m) and np.isfinite(positions_m[t, marker]).all()
    ]
    values = predict(np.concatenate((frames, np.asarray(anchors, dtype=int))))
    fill = values[: len(frames)]
    if not anchors:
        return fill
    errors = values[len(frames) :] - positions_m[anchors, marker]
    if len(anchors) == 1:
        return fill - errors[0]
    a = ((frames - anchors[0]) / (anchors[1] - anchors[0]))[:, None]
    return fill - ((1 - a) * errors[0] + a * errors[1])


def _fill_from_donors(
    method: str,
    positions_m: FloatArray,
    options: RepairOptions,
    choose: Callable[[FloatArray, int, IntArray], IntArray],
    predictor: Predictor,
    min_donors: int,
) -> RepairResult:
    positions = np.asarray(positions_m, dtype=float)
    out = positions.copy()
    seen = visible(positions)
    filled = np.zeros(seen.shape, dtype=bool)
    for gap in find_gaps(seen, options.targets):
        if _long(gap, options):
            continue
        m = gap.marker
        for segment in donor_segments(seen, gap):
            donors = choose(positions, m, segment.donors)
            donors, train = training_frames(seen, m, donors)
            if donors.size < min_donors or train.sum() < 2:
                continue
            # anchors are usable only where the donors are visible too
            usable: BoolArray = np.asarray(seen[:, donors].all(axis=1))
            masked = np.where(usable[:, None, None], positions, np.nan)

            def predict(
                frames: IntArray, m: int = m, donors: IntArray = donors, train: BoolArray = train
            ) -> FloatArray:
                return predictor(positions, m, donors, train, frames)

            fill = end_ramp(masked, m, segment.start, segment.stop, predict)
            out[segment.start : segment.stop, m] = fill
            filled[segment.start : segment.stop, m] = True
    return _result(method, positions, out, filled)


def _all_donors(positions_m: FloatArray, marker: int, donors: IntArray) -> IntArray:
    return np.asarray(donors, dtype=int)


def _steadiest(count: int) -> Callable[[FloatArray, int, IntArray], IntArray]:
    def choose(positions_m: FloatArray, marker: int, donors: IntArray) -> IntArray:
        spread = distance_spread_m(positions_m, marker, donors)
        return np.asarray(donors, dtype=int)[np.argsort(spread, kind="stable")[:count]]

    return choose


def pattern_predict(
    positions_m: FloatArray, marker: int, donors: IntArray, train: BoolArray, frames: IntArray
) -> FloatArray:
    """The donor's position plus its mean offset to the marker over the training frames."""
    donor = int(donors[0])
    offset = np.mean(positions_m[train, marker] - positions_m[train, donor], axis=0)
    out: FloatArray = positions_m[frames, donor] + offset
    return out


def pattern(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Nexus' pattern fill (module docstring)."""
    return _fill_from_donors("pattern", positions_m, options, _steadiest(1), pattern_predict, 1)


def kabsch(reference: FloatArray, current: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares rigid motions carrying ``reference (K, 3)`` onto each ``current (F, K, 3)``:
    rotations ``(F, 3, 3)`` and translations ``(F, 3)`` with ``current ~ R reference + p``
    (Kabsch: the SVD of the cross-covariance, a reflection turned into a rotation)."""
    ref_c = reference - reference.mean(axis=0)
    centre = current.mean(axis=1)
    cur_c = current - centre[:, None, :]
    H = np.einsum("ki,fkj->fij", ref_c, cur_c)
    U, _, Vt = np.linalg.svd(H)
    sign = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", U, Vt)))
    D = np.ones((len(current), 3))
    D[:, 2] = np.where(sign == 0, 1.0, sign)
    R = np.einsum("fji,fj,fkj->fik", Vt, D, U)  # V diag(D) U^T
    p = centre - np.einsum("fij,j->fi", R, reference.mean(axis=0))
    return R, p


def rigid_reference(
    positions_m: FloatArray, marker: int, donors: IntArray, train: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """The cluster's reference shape ``(K, 3)`` and the marker's place ``(3,)`` in it: every
    training frame (at most ``MAX_REFERENCE_FRAMES``, evenly spaced) carried onto the first one
    by its Kabsch fit, then averaged."""
    frames = np.flatnonzero(train)
    if len(frames) > MAX_REFERENCE_FRAMES:  # evenly spaced: the mean shape is as good
        frames = frames[np.linspace(0, len(frames) - 1, MAX_REFERENCE_FRAMES).astype(int)]
    cluster = positions_m[frames][:, donors]
    R, p = kabsch(cluster[0], cluster)
    # inverse motion: x_ref = R^T (x - p)
    back = np.einsum("fji,fkj->fki", R, cluster - p[:, None, :])
    target = np.einsum("fji,fj->fi", R, positions_m[frames, marker] - p)
    return back.mean(axis=0), target.mean(axis=0)


def rigid_predict(
    positions_m: FloatArray, marker: int, donors: IntArray, train: BoolArray, frames: IntArray
) -> FloatArray:
    """The marker carried by the Kabsch fit of the cluster's reference shape in each frame."""
    shape, place = rigid_reference(positions_m, marker, donors, train)
    R, p = kabsch(shape, positions_m[frames][:, donors])
    out: FloatArray = np.einsum("fij,j->fi", R, place) + p
    return out


def rigid_donors(clusters: Clusters, count: int) -> Callable[[FloatArray, int, IntArray], IntArray]:
    """The donors of a rigid fill: the marker's cluster when at least 3 of its other members
    are visible, else its visible members completed up to ``count`` with the steadiest other
    visible markers (module docstring)."""
    steadiest = _steadiest(count)

    def choose(positions_m: FloatArray, marker: int, donors: IntArray) -> IntArray:
        for cluster in clusters or ():
            if marker in cluster:
                members = np.asarray([d for d in donors if d in cluster and d != marker], int)
                if members.size >= 3:
                    return members
                others = np.asarray([d for d in donors if d not in members], int)
                extra = steadiest(positions_m, marker, others)[: count - members.size]
                return np.concatenate((members, extra))
        return steadiest(positions_m, marker, donors)

    return choose


def rigid(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Nexus' rigid-body fill (module docstring)."""
    resolved = resolve_clusters(np.asarray(positions_m, dtype=float), clusters)
    choose = rigid_donors(resolved, options.rigid_donors)
    return _fill_from_donors("rigid", positions_m, options, choose, rigid_predict, 3)


def pca_weights(
    positions_m: FloatArray, marker: int, donors: IntArray, train: BoolArray, sigma_m: float
) -> FloatArray:
    """``w_j = exp(-d_j^2 / (2 sigma^2))``, ``d_j`` the donor's mean distance to the marker over
    the training frames."""
    d = np.linalg.norm(
        positions_m[train][:, donors] - positions_m[train, marker][:, None, :], axis=-1
    ).mean(axis=0)
    out: FloatArray = np.exp(-(d**2) / (2 * sigma_m**2))
    return out


def principal_axes(Z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Singular values (descending) and right singular vectors (columns) of ``Z (F, P)``, from
    the eigen-decomposition of ``Z^T Z`` (``scipy.linalg.eigh``: a few ms where the SVD of
    ``Z`` takes tens)."""
    eigenvalues, vectors = eigh(Z.T @ Z)
    order = np.argsort(eigenvalues)[::-1]
    return np.sqrt(np.clip(eigenvalues[order], 0.0, None)), vectors[:, order]


def components_kept(singular_values: FloatArray) -> int:
    """The fewest leading components whose singular values sum to ``PCA_VARIANCE_KEPT`` of
    the total (at least 1)."""
    total = float(singular_values.sum())
    if total <= 0:
        return 1
    return int(np.searchsorted(np.cumsum(singular_values) / total, PCA_VARIANCE_KEPT)) + 1


def pca_predict_with(sigma_m: float) -> Predictor:
    """The weighted-PCA reconstruction of the module docstring, donor scale ``sigma_m``."""

    def predict(
        positions_m: FloatArray, marker: int, donors: IntArray, train: BoolArray, frames: IntArray
    ) -> FloatArray:
        K = len(donors)
        w = np.concatenate(
            ([PCA_MISSING_WEIGHT], pca_weights(positions_m, marker, donors, train, sigma_m))
        )
        w = np.repeat(w, 3)
        cols = np.concatenate(([marker], donors))

        def local(rows: IntArray | BoolArray) -> tuple[FloatArray, FloatArray]:
            # a coordinate system moving with the subject: the donors' mean, frame by frame
            block = positions_m[rows][:, cols]
            centre = block[:, 1:].mean(axis=1, keepdims=True)
            return (block - centre).reshape(len(block), 3 * (K + 1)), centre[:, 0]

        N, _ = local(train)
        N0 = N.copy()
        N0[:, :3] = 0.0
        mean, mean0 = N.mean(axis=0), N0.mean(axis=0)
        std = N.std(axis=0)
        std[std == 0] = 1.0
        Nn = (N - mean) / std * w
        N0n = (N0 - mean0) / std * w
        s, V = principal_axes(Nn)
        s0, V0 = principal_axes(N0n)
        k = max(components_kept(s), components_kept(s0))
        V, V0 = V[:, :k], V0[:, :k]
        M0, centre = local(frames)
        M0[:, :3] = 0.0
        M0n = (M0 - mean0) / std * w
        recon = M0n @ V0 @ (V.T @ V0) @ V.T
        y = mean[:3] + recon[:, :3] * std[:3] / w[:3]
        out: FloatArray = y + centre
        return out

    return predict


def pca(
    positions_m: FloatArray, rate_hz: float, clusters: Clusters, options: RepairOptions
) -> RepairResult:
    """Gloersen & Federolf's weighted PCA fill (module docstring)."""
    return _fill_from_donors(
        "pca", positions_m, options, _all_donors, pca_predict_with(options.pca_sigma_m), 1
    )
