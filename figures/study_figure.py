"""The study curve of a batch: a metric (mean +- std over repeats) against the swept parameter,
with the thesis' own numbers where it has them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

Line = tuple[Sequence[float | None], Sequence[float | None]]
LOG_AXIS_SPAN = 50.0
"""A numeric parameter whose largest value is over this many times its smallest (all > 0) is
drawn on a log axis (particles 100 .. 50 000; not noise pi/90 .. pi/900)."""


@dataclass(frozen=True)
class Reference:
    """Reference numbers drawn beside ours: per swept value, the per-marker numbers (or one
    number), None where the reference has none."""

    label: str
    values: Sequence[Sequence[float] | float | None]


def log_axis(values: Sequence[object]) -> bool:
    """Whether swept ``values`` span decades (a log axis shows them evenly)."""
    numeric = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    return (
        len(numeric) == len(values)
        and len(numeric) > 2
        and min(numeric) > 0
        and max(numeric) / min(numeric) > LOG_AXIS_SPAN
    )


def _array(values: Sequence[float | None], fill: float = np.nan) -> np.ndarray:
    return np.asarray([fill if v is None else v for v in values], dtype=float)


def study_figure(
    parameter: str,
    values: Sequence[object],
    lines: Mapping[str, Line],
    y_label: str,
    title: str | None = None,
    reference: Reference | None = None,
) -> Figure:
    """``lines``: label -> (means, stds), one per value of ``values``.

    One line: drawn with its std as error bars. Several (one per marker): the mean over them as
    a bold line, their spread (min to max) as a band, each as a thin line. ``reference`` (the
    thesis): its mean over markers as squares, its spread as error bars, marked as such.
    Numeric parameters spanning decades get a log axis; others are placed evenly and labelled.
    """
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    x = np.asarray(values, dtype=float) if numeric else np.arange(len(values), dtype=float)
    figure = Figure(figsize=(8.0, 4.5))
    ax = figure.subplots()
    if len(lines) == 1:
        ((label, (means, stds)),) = lines.items()
        ax.errorbar(x, _array(means), yerr=_array(stds, 0.0), marker="o", capsize=3, label=label)
    elif lines:
        per_marker = np.vstack([_array(means) for means, _ in lines.values()])
        known = ~np.isnan(per_marker)
        counted = known.any(axis=0)
        safe = np.where(known, per_marker, 0.0)
        mean = np.where(counted, safe.sum(axis=0) / np.maximum(known.sum(axis=0), 1), np.nan)
        low = np.where(counted, np.where(known, per_marker, np.inf).min(axis=0), np.nan)
        high = np.where(counted, np.where(known, per_marker, -np.inf).max(axis=0), np.nan)
        for row in per_marker:
            ax.plot(x, row, color="C0", alpha=0.25, linewidth=0.8)
        ax.fill_between(x, low, high, color="C0", alpha=0.18,
                        label=f"spread over {len(lines)} markers (min-max)")
        ax.plot(x, mean, color="C0", marker="o", linewidth=2.2, label="mean over markers")
    if reference is not None:
        _draw_reference(ax, x, reference)
    if numeric and log_axis(list(values)):
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(x, [str(v) for v in values], rotation=20, ha="right")
    ax.set_xlabel(parameter)
    ax.set_ylabel(y_label)
    ax.set_title(title or f"{y_label} against {parameter}")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small")
    return figure


def _draw_reference(ax: Axes, x: np.ndarray, reference: Reference) -> None:
    centre, below, above, where = [], [], [], []
    for i, entry in enumerate(reference.values):
        if entry is None:
            continue
        numbers = np.atleast_1d(np.asarray(entry, dtype=float))
        where.append(x[i])
        centre.append(numbers.mean())
        below.append(numbers.mean() - numbers.min())
        above.append(numbers.max() - numbers.mean())
    if not where:
        return
    ax.errorbar(
        np.asarray(where), np.asarray(centre), yerr=np.vstack([below, above]), color="black",
        marker="s", markersize=6, linestyle="--", linewidth=1.2, capsize=4, label=reference.label,
    )
