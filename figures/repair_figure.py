"""A repair job's report figure: one marker's repaired trajectory with its uncertainty band.

Per coordinate (x, y, z, one panel each, mm) against time: the measured samples as points, the
filled samples as a line (the repair's posterior mean ``mu_t``) inside its 95 % band
``mu_t +- 1.96 sigma_t`` (``sigma_t``: the posterior std of the sample, per axis or one number
per sample, e.g. the stored repair result's RMS over the axes), and the samples the repair left
missing shaded grey. A sample is *filled* where the mask says so, *measured* where it is not
filled and has a position, *left missing* where it has none (NaN). Where a filled sample has no
std (a baseline method), it is drawn without a band.

Artists carry a ``gid`` (``measured``, ``filled``, ``band``, ``missing``) so tests and callers
find them without reading pixels.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

Z_95 = 1.96
"""The two-sided 95 % quantile of the standard normal: the band is mean +- Z_95 std."""
AXES = "xyz"


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The ``[start, stop)`` index ranges where a 1-D boolean ``mask`` is True."""
    padded = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def repair_figure(
    label: str,
    rate_hz: float,
    positions_m: np.ndarray,
    std_m: np.ndarray,
    filled: np.ndarray,
    *,
    start_frame: int = 0,
    title: str = "",
) -> Figure:
    """One marker's repair (module docstring).

    ``positions_m (T, 3)``: the repaired positions (NaN: left missing); ``std_m (T,)`` or
    ``(T, 3)``: the posterior std of the filled samples (read only where ``filled``);
    ``filled (T,)``: the samples the repair filled. Time is ``(start_frame + t) / rate_hz`` s
    (``start_frame``: the capture frame of row 0, for a window of a longer capture). ``title``
    is a line above the marker and its counts (measured, filled, left missing).
    """
    positions = np.asarray(positions_m, dtype=float)
    filled = np.asarray(filled, dtype=bool)
    frames = positions.shape[0]
    if positions.shape != (frames, 3) or filled.shape != (frames,):
        raise ValueError(
            f"positions_m must be (T, 3) and filled (T,), got {positions.shape} and "
            f"{filled.shape}"
        )
    std = np.asarray(std_m, dtype=float)
    std = np.broadcast_to(std[:, None] if std.ndim == 1 else std, (frames, 3))
    t = (start_frame + np.arange(frames)) / rate_hz
    half_s = 0.5 / rate_hz
    present = np.isfinite(positions).all(axis=1)
    measured = present & ~filled
    left = ~present & ~filled
    figure = Figure(figsize=(8.0, 6.5))
    axes = figure.subplots(3, 1, sharex=True)
    for k, ax in enumerate(axes):
        x_mm = positions[:, k] * 1000
        s_mm = std[:, k] * 1000
        ax.plot(t[measured], x_mm[measured], ".", ms=3, color="k", label="measured",
                gid="measured")
        mean_mm = np.where(filled, x_mm, np.nan)
        ax.plot(t, mean_mm, "-", color="tab:blue", lw=1.5, label="filled (posterior mean)",
                gid="filled")
        banded = filled & np.isfinite(s_mm) & np.isfinite(x_mm)
        if banded.any():
            ax.fill_between(
                t,
                np.where(banded, x_mm - Z_95 * s_mm, 0.0),
                np.where(banded, x_mm + Z_95 * s_mm, 0.0),
                where=banded,
                color="tab:blue",
                alpha=0.25,
                lw=0,
                label="95 % interval",
                gid="band",
            )
        for i, (a, b) in enumerate(runs(left)):
            ax.axvspan(t[a] - half_s, t[b - 1] + half_s, color="0.85", lw=0, zorder=0,
                       label="left missing" if i == 0 else None, gid="missing")
        ax.set_ylabel(f"{AXES[k]} (mm)")
    counts = (
        f"marker '{label}': {int(measured.sum())} measured, {int(filled.sum())} filled, "
        f"{int(left.sum())} left missing"
    )
    axes[0].set_title(f"{title}\n{counts}" if title else counts, fontsize=9)
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time (s)")
    figure.tight_layout()
    return figure
