"""Gap filling of reconstructed marker trajectories, as motion-capture software does after
triangulation: the holes a marker's trajectory has where fewer than two cameras saw it.

``spline_fill`` is the commercial systems' default ("spline fill"): per marker, the cubic
spline through every frame with a sample,

    s(t) = a_k + b_k (t - t_k) + c_k (t - t_k)^2 + d_k (t - t_k)^3  on [t_k, t_{k+1}],

twice continuously differentiable at the samples t_k (frame indices), with scipy's not-a-knot
end conditions (``scipy.interpolate.CubicSpline``; a cubic polynomial trajectory is then
reproduced exactly), evaluated only at the frames of interior gaps. Frames before a marker's
first sample or after its last stay NaN (a spline extrapolated past its data is a guess, not
a fill), and so do gaps longer than ``max_gap_frames`` (systems cap the fill length).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from engine.geometry import BoolArray, FloatArray


def spline_fill(
    positions_m: FloatArray, max_gap_frames: int | None = None
) -> tuple[FloatArray, BoolArray]:
    """Fill the interior gaps of trajectories ``(T, M, D)`` (NaN: no sample; a frame with any
    NaN coordinate is a gap) with each marker's cubic spline through its samples (module
    docstring). Returns the filled trajectories ``(T, M, D)`` (samples unchanged, bit for bit)
    and ``filled_mask`` ``(T, M)``: the frames that were filled. A marker with fewer than 2
    samples is left as it is; ``max_gap_frames`` (None: no limit) is the longest run of
    missing frames that is filled."""
    if max_gap_frames is not None and max_gap_frames < 0:
        raise ValueError(f"max_gap_frames must be >= 0, got {max_gap_frames}")
    positions = np.asarray(positions_m, dtype=float)
    filled = positions.copy()
    frames, markers, _ = positions.shape
    mask = np.zeros((frames, markers), dtype=bool)
    sampled = np.isfinite(positions).all(axis=-1)  # (T, M)
    for m in range(markers):
        samples = np.flatnonzero(sampled[:, m])
        if samples.size < 2:
            continue
        gaps = np.flatnonzero(~sampled[samples[0] : samples[-1], m]) + samples[0]
        if gaps.size == 0:
            continue
        after = np.searchsorted(samples, gaps)  # the sample after each gap frame
        length = samples[after] - samples[after - 1] - 1  # of the gap the frame is in
        if max_gap_frames is not None:
            gaps = gaps[length <= max_gap_frames]
        if gaps.size == 0:
            continue
        spline = CubicSpline(samples, positions[samples, m], axis=0)
        filled[gaps, m] = spline(gaps)
        mask[gaps, m] = True
    return filled, mask
