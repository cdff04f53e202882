"""Report figures of a run or a study, rendered server-side with matplotlib (Agg backend).

Each figure function takes what a stored job holds (its run spec and result arrays, or a
batch's aggregated rows) and returns a matplotlib Figure; ``render`` turns it into PNG or SVG.
"""

from figures.render import FORMATS, render
from figures.run_figures import RUN_FIGURES
from figures.study_figure import study_figure

__all__ = ["FORMATS", "RUN_FIGURES", "render", "study_figure"]
