"""The chronogram marks the thesis' count check and the geometric observability distinctly."""

import numpy as np
from matplotlib.colors import to_hex

from engine import RunSpec, run
from figures import RUN_FIGURES, render
from figures.run_figures import UNOBSERVABLE_COLOUR


def _chronogram(spec_dict):
    spec = RunSpec.model_validate(spec_dict)
    result = run(spec)
    return result, RUN_FIGURES["chronogram"](spec, result.arrays, result.run_summary)


def test_unobservable_frames_and_cells_are_marked_apart_from_count_violations():
    # corridor-5-cams at 40 degrees: the count check breaks in some frames, the geometric
    # check in more.
    result, figure = _chronogram(
        {"scene": {"preset": "corridor-5-cams"}, "filter": {"particles": 50}, "seed": 1,
         "min_crossing_angle_deg": 40}
    )
    summary = result.summary
    broken, unobservable = summary["hypothesis_violations"], summary["observability_violations"]
    assert 0 < len(broken) < len(unobservable)
    ax = figure.axes[0]
    count_marks, geometric_marks, *hatched = ax.collections
    assert len(count_marks.get_offsets()) == len(broken)
    np.testing.assert_array_equal(geometric_marks.get_offsets()[:, 0], unobservable)
    assert to_hex(geometric_marks.get_facecolor()[0]) != to_hex(count_marks.get_facecolor()[0])
    # One hatched bar per stretch of unobservable frames, on the right marker's row.
    observable = result.arrays["observable"]
    assert [c.get_hatch() for c in hatched] == ["////"] * len(hatched)
    bars = {round(float(c.get_paths()[0].vertices[:, 1].min()) + 0.45): c for c in hatched}
    assert set(bars) == {m + 1 for m in range(observable.shape[1]) if not observable[:, m].all()}
    assert to_hex(hatched[0].get_edgecolor()[0]) == UNOBSERVABLE_COLOUR
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[0].startswith("count check broken") and "40 deg" in legend[1]
    assert legend[2].startswith("marker not observable")
    assert render(figure, "png")[:4] == b"\x89PNG"


def test_co_located_cameras_hatch_every_cell_without_a_count_violation():
    result, figure = _chronogram(
        {"scene": {"preset": "seed-cube", "frames": 15, "obstacles": [],
                   "cameras": [{"position_m": [0.0, -15.0]}] * 5},
         "filter": {"particles": 50}}
    )
    assert result.summary["hypothesis_violations"] == []
    ax = figure.axes[0]
    geometric_marks, *hatched = ax.collections
    assert len(geometric_marks.get_offsets()) == 15
    assert len(hatched) == 8  # one full-length bar per marker
    for bar in hatched:
        xs = bar.get_paths()[0].vertices[:, 0]
        assert xs.min() == -0.5 and xs.max() == 14.5
