"""Figure functions on a stored-like result: valid PNG / SVG with drawn data."""

import io

import numpy as np
import pytest
from matplotlib.image import imread

from engine import RunSpec, run
from engine.thesis_reference import reference_values
from figures import FORMATS, RUN_FIGURES, render, study_figure
from figures.render import DPI
from figures.study_figure import Reference


@pytest.fixture(scope="module")
def stored():
    spec = RunSpec.model_validate(
        {
            "scene": {"preset": "corridor-5-cams", "frames": 120},
            "filter": {"particles": 200},
            "seed": 1,
        }
    )
    result = run(spec)
    return spec, result.arrays, result.run_summary


@pytest.mark.parametrize("name", sorted(RUN_FIGURES))
def test_run_figure_png(stored, name):
    figure = RUN_FIGURES[name](*stored)
    ax = figure.axes[0]
    assert ax.get_title() and ax.get_ylabel() and any(a.get_xlabel() for a in figure.axes)
    assert ax.lines or ax.images or ax.collections  # something carrying data was drawn
    png = render(figure, "png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(io.BytesIO(png), format="png")
    width_in, height_in = figure.get_size_inches()
    assert image.shape[1] >= 0.8 * width_in * DPI and image.shape[0] >= 0.8 * height_in * DPI
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_svg_and_unknown_format(stored):
    svg = render(RUN_FIGURES["errors"](*stored), "svg").decode()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg and "error (mm)" in svg
    with pytest.raises(ValueError, match="format"):
        render(RUN_FIGURES["errors"](*stored), "gif")
    assert set(FORMATS) == {"png", "svg"}


def test_scene_figure_draws_cameras_obstacles_and_paths(stored):
    figure = RUN_FIGURES["scene"](*stored)
    ax = figure.axes[0]
    assert len(ax.lines) == 2 + 2 * 8  # two walls, truth and estimate per marker
    np.testing.assert_allclose(ax.collections[0].get_offsets().data[:, 1].max(), 15.0)


def test_chronogram_marks_broken_frames(stored):
    figure = RUN_FIGURES["chronogram"](*stored)
    marks = figure.axes[0].collections[0].get_offsets()
    assert len(marks) == len(stored[2].hypothesis_violations) > 0


def test_study_figure_log_axis_mean_band_and_thesis_reference():
    counts = [100, 1000, 10000]
    lines = {
        f"M{m}": ([m * 100 / n**0.5 for n in counts], [1.0, 1.0, None]) for m in (1, 2, 3)
    }
    thesis = reference_values("filter.particles", "mean_error_mm", counts)
    assert thesis is not None
    reference = Reference(f"thesis table {thesis[0].table}", thesis[1])
    figure = study_figure("filter.particles", counts, lines, "ERM (mm)", reference=reference)
    ax = figure.axes[0]
    assert ax.get_xscale() == "log" and ax.get_xlabel() == "filter.particles"
    assert ax.get_ylabel() == "ERM (mm)"
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["spread over 3 markers (min-max)", "mean over markers", "thesis table 3"]
    mean = next(line for line in ax.lines if line.get_label() == "mean over markers")
    np.testing.assert_allclose(mean.get_ydata(), [20.0, 2 * 100 / 1000**0.5, 2.0])
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(1.0) and band.max() == pytest.approx(30.0)
    squares = next(c for c in ax.containers if c.get_label() == "thesis table 3").lines[0]
    np.testing.assert_allclose(squares.get_xdata(), counts)
    np.testing.assert_allclose(
        squares.get_ydata(), [np.mean(v) for v in thesis[1]], rtol=1e-12
    )
    svg = render(figure, "svg").decode()
    assert "thesis table 3" in svg and render(figure, "png")[:4] == b"\x89PNG"


def test_study_figure_linear_axis_for_a_narrow_span():
    figure = study_figure("scene.noise_std_rad", [0.0035, 0.0058, 0.0175, 0.035],
                          {"M1": ([1.0, 2.0, 3.0, 4.0], [0.1] * 4)}, "ERM (mm)")
    assert figure.axes[0].get_xscale() == "linear"


def test_study_figure_categorical_parameter():
    figure = study_figure(
        "scene.preset",
        ["seed-cube", "corridor-5-cams"],
        {"M1": ([50.0, None], [1.0, 2.0])},
        "P(error <= 100 mm)",
    )
    ax = figure.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["seed-cube", "corridor-5-cams"]
