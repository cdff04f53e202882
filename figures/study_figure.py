"""The study curve of a batch: a metric (mean +- std over repeats) against the swept parameter."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

Line = tuple[Sequence[float | None], Sequence[float | None]]


def study_figure(
    parameter: str,
    values: Sequence[object],
    lines: Mapping[str, Line],
    y_label: str,
    title: str | None = None,
) -> Figure:
    """One line per entry of ``lines`` (label -> (means, stds), one per value of ``values``).

    Numeric parameters spanning over 50x get a log axis; others are placed evenly and labelled.
    """
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    x = np.asarray(values, dtype=float) if numeric else np.arange(len(values), dtype=float)
    figure = Figure(figsize=(8.0, 4.5))
    ax = figure.subplots()
    for label, (means, stds) in lines.items():
        y = np.asarray([np.nan if v is None else v for v in means], dtype=float)
        err = np.asarray([0.0 if v is None else v for v in stds], dtype=float)
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
    if numeric and len(x) > 2 and x.min() > 0 and x.max() / x.min() > 50:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(x, [str(v) for v in values], rotation=20, ha="right")
    ax.set_xlabel(parameter)
    ax.set_ylabel(y_label)
    ax.set_title(title or f"{y_label} against {parameter}")
    ax.grid(alpha=0.3)
    if lines:
        ax.legend(ncol=4, fontsize="small")
    return figure
