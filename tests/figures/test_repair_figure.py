"""The repair job's report figure (``figures.repair_figure``).

On a synthetic repair result the band's polygon vertices are exactly mean +- 1.96 std of the
filled samples (per axis std, and one std per sample), the line is the filled samples only, the
points the measured ones, the grey spans the samples left missing; the title counts them. Then
a real repair job through the service (100 gap-free frames of Eb015pi.c3d with an 8-frame gap cut
in one marker, the worker's smoother):
``GET /jobs/{id}/figures/repair.{png,svg}?marker=`` returns a PNG and an SVG, 409 while queued,
404 for no job, 422 naming ``marker`` for an unknown label and on a job that is not a repair.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from engine.formats import MarkerRecording, read_markers
from figures import render
from figures.repair_figure import Z_95, repair_figure, runs
from tests.api.test_recordings import _problem, eb015pi, empty_recordings, upload_csv
from tests.service.fixtures import Backend, Processes, wait_status

__all__ = ["eb015pi"]

RATE_HZ = 50.0
START = 7


def _synthetic(per_axis: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(4)
    frames = 60
    positions = np.cumsum(rng.normal(0, 0.002, (frames, 3)), axis=0) + np.array([0.1, 0.2, 0.9])
    filled = np.zeros(frames, dtype=bool)
    filled[[*range(12, 25), *range(40, 44), 50]] = True
    positions[[*range(30, 36), *range(55, 60)]] = np.nan  # left missing
    std = rng.uniform(0.001, 0.02, (frames, 3) if per_axis else frames)
    return positions, std, filled


def _by_gid(ax: Axes, gid: str) -> list[Any]:
    return [a for a in [*ax.lines, *ax.collections, *ax.patches] if a.get_gid() == gid]


@pytest.mark.parametrize("per_axis", [True, False])
def test_the_band_is_mean_plus_minus_1_96_std_of_the_filled_samples(per_axis: bool) -> None:
    positions, std, filled = _synthetic(per_axis)
    figure = repair_figure("RHEE", RATE_HZ, positions, std, filled, start_frame=START,
                           title="synthetic")
    t = (START + np.arange(len(filled))) / RATE_HZ
    present = np.isfinite(positions).all(axis=1)
    measured, left = present & ~filled, ~present & ~filled
    axes = figure.axes
    assert len(axes) == 3
    std3 = std if per_axis else np.repeat(std[:, None], 3, axis=1)
    for k, ax in enumerate(axes):
        mean_mm, std_mm = positions[:, k] * 1000, std3[:, k] * 1000
        lower, upper = mean_mm - Z_95 * std_mm, mean_mm + Z_95 * std_mm
        (band,) = _by_gid(ax, "band")
        assert isinstance(band, PolyCollection)
        seen_lower, seen_upper = set(), set()
        for path in band.get_paths():
            for x, y in np.asarray(path.vertices, dtype=float):
                i = int(np.rint(x * RATE_HZ)) - START
                assert abs(t[i] - x) < 1e-12 and filled[i], (k, x)
                if abs(y - lower[i]) < 1e-9:
                    seen_lower.add(i)
                elif abs(y - upper[i]) < 1e-9:
                    seen_upper.add(i)
                else:
                    pytest.fail(f"band vertex ({x}, {y}) off mean +- 1.96 std at frame {i}")
        # one polygon per filled run, every filled sample on both edges
        assert len(band.get_paths()) == len(runs(filled)) == 3
        assert seen_lower == seen_upper == set(np.flatnonzero(filled))

        (line,) = _by_gid(ax, "filled")
        assert isinstance(line, Line2D)
        np.testing.assert_array_equal(line.get_xdata(), t)
        np.testing.assert_array_equal(line.get_ydata(), np.where(filled, mean_mm, np.nan))
        (points,) = _by_gid(ax, "measured")
        np.testing.assert_array_equal(points.get_xdata(), t[measured])
        np.testing.assert_array_equal(points.get_ydata(), mean_mm[measured])

        spans = _by_gid(ax, "missing")
        assert len(spans) == 2
        extents = sorted(
            (float(np.min(s.get_xy()[:, 0])), float(np.max(s.get_xy()[:, 0])))
            if not isinstance(s, Rectangle) else (s.get_x(), s.get_x() + s.get_width())
            for s in spans)
        half = 0.5 / RATE_HZ
        expected = [(t[a] - half, t[b - 1] + half) for a, b in runs(left)]
        np.testing.assert_allclose(extents, expected, atol=1e-12)
        assert ax.get_ylabel() == f"{'xyz'[k]} (mm)"
    title = axes[0].get_title()
    assert title == (f"synthetic\nmarker 'RHEE': {int(measured.sum())} measured, "
                     f"{int(filled.sum())} filled, {int(left.sum())} left missing")
    assert render(figure, "png").startswith(b"\x89PNG")


def test_a_filled_sample_without_std_gets_no_band_and_shapes_are_checked() -> None:
    positions, _, filled = _synthetic(True)
    figure = repair_figure("A", RATE_HZ, positions, np.full(len(filled), np.nan), filled)
    assert not any(_by_gid(ax, "band") for ax in figure.axes)
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        repair_figure("A", RATE_HZ, positions[:, :2], np.zeros(len(filled)), filled)


def test_a_repair_jobs_figure_through_the_service(
    sqlite_backend: Backend, procs: Processes, eb015pi: Path
) -> None:
    sqlite_backend.reset()
    empty_recordings(sqlite_backend)
    original = read_markers(eb015pi)
    positions = original.positions_m[50:150].copy()
    assert not np.isnan(positions).any()
    positions[40:48, 1] = np.nan  # an 8-frame gap of RFT2, inside its 3-marker cluster
    clip = MarkerRecording(labels=original.labels, rate_hz=original.rate_hz,
                           positions_m=positions)
    url = procs.server(sqlite_backend)
    with httpx.Client(base_url=url, timeout=60) as api:
        rid = upload_csv(api, clip)
        response = api.post("/jobs", json={"repair": {
            "recording_id": rid, "method": "smoother", "max_gap_frames": 10}})
        assert response.status_code == 202, response.text
        job_id = response.json()["id"]
        response = api.post("/jobs", json={"scene": {"preset": "seed-cube", "frames": 5},
                                           "filter": {"particles": 50}, "seed": 1})
        assert response.status_code == 202, response.text
        planar_id = response.json()["id"]
        _problem(api.get(f"/jobs/{job_id}/figures/repair.png"), 409)  # queued
        _problem(api.get(f"/jobs/{job_id + 1000}/figures/repair.png"), 404)

        procs.worker(sqlite_backend)
        for job in (job_id, planar_id):
            assert wait_status(api, job, timeout_s=120)["status"] == "succeeded"
        summary = api.get(f"/jobs/{job_id}/result").json()
        label = original.labels[1]
        assert summary["filled"] == summary["markers"][1]["filled"] == 8
        png = api.get(f"/jobs/{job_id}/figures/repair.png", params={"marker": label})
        assert png.status_code == 200, png.text
        assert png.headers["content-type"] == "image/png"
        assert png.content.startswith(b"\x89PNG\r\n\x1a\n")
        svg = api.get(f"/jobs/{job_id}/figures/repair.svg", params={"marker": label})
        assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg")
        assert b"<svg" in svg.content[:2000]
        assert f'filename="job-{job_id}-repair-{label}.svg"' in svg.headers["content-disposition"]
        default = api.get(f"/jobs/{job_id}/figures/repair.svg")  # the most filled marker
        assert default.status_code == 200
        assert f"repair-{label}.svg" in default.headers["content-disposition"]

        body = _problem(api.get(f"/jobs/{job_id}/figures/repair.png",
                                params={"marker": "NOPE"}), 422)
        assert "marker" in body["detail"] and "NOPE" in body["detail"]
        body = _problem(api.get(f"/jobs/{planar_id}/figures/repair.png",
                                params={"marker": "M1"}), 422)
        assert "marker" in body["detail"] and "not a repair job" in body["detail"]
