"""Figure functions on a stored-like result: valid PNG / SVG with drawn data."""

import io

import numpy as np
import pytest
from matplotlib.image import imread

from engine import RunSpec, run
from figures import FORMATS, RUN_FIGURES, render, study_figure
from figures.render import DPI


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
    return spec, result.arrays, result.summary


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
    assert len(marks) == len(stored[2]["hypothesis_violations"]) > 0


def test_study_figure_log_axis_and_labels():
    lines = {
        f"M{m}": ([100 / n**0.5 for n in (100, 1000, 10000)], [1.0, 1.0, None]) for m in (1, 2, 3)
    }
    figure = study_figure("filter.particles", [100, 1000, 10000], lines, "ERM (mm)")
    ax = figure.axes[0]
    assert ax.get_xscale() == "log" and ax.get_xlabel() == "filter.particles"
    assert ax.get_ylabel() == "ERM (mm)" and len(ax.get_legend().get_texts()) == 3
    assert render(figure, "png")[:4] == b"\x89PNG"


def test_study_figure_categorical_parameter():
    figure = study_figure(
        "scene.preset",
        ["seed-cube", "corridor-5-cams"],
        {"M1": ([50.0, None], [1.0, 2.0])},
        "P(error <= 100 mm)",
    )
    ax = figure.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["seed-cube", "corridor-5-cams"]
