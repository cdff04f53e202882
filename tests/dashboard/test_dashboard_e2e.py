"""The dashboard in a real headless Chromium, against a real API server and worker.

Debian's chromium is driven by Playwright (no browser download). Screenshots are saved under
``artifacts/dashboard/`` as test artifacts.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import httpx
import pytest
from matplotlib.image import imread

from engine.studies import STUDIES
from figures.render import DPI
from tests.dashboard.browser import ARTIFACTS
from tests.service.fixtures import wait_for

TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service


def _painted_pixels(page: object, selector: str) -> int:
    """Non-white pixels of a canvas: it carries a drawing, not just an empty box."""
    return int(
        page.evaluate(  # type: ignore[attr-defined]
            """(sel) => { const c = document.querySelector(sel);
             const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
             let n = 0; for (let i = 0; i < d.length; i += 4)
               if (d[i + 3] > 0 && (d[i] < 240 || d[i + 1] < 240 || d[i + 2] < 240)) n++;
             return n; }""",
            selector,
        )
    )


def test_submit_watch_inspect_and_download(service: str, page: object, tmp_path: Path) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    pg = page
    pg.goto(f"{service}/#/new")  # type: ignore[attr-defined]
    form = pg.locator("#job-form")  # type: ignore[attr-defined]
    form.locator("[name=preset]").select_option("seed-cube")
    form.locator("[name=method]").select_option("bootstrap")
    form.locator("[name=particles]").fill("1000")
    form.locator("[name=name]").fill("e2e seed-cube")
    pg.screenshot(path=str(ARTIFACTS / "submit.png"))  # type: ignore[attr-defined]
    form.locator("button[type=submit]").click()

    pg.wait_for_url("**/#/jobs/*", timeout=TIMEOUT_MS)  # type: ignore[attr-defined]
    job_id = int(pg.url.rsplit("/", 1)[1])  # type: ignore[attr-defined]
    pg.locator(".status.succeeded").wait_for(timeout=TIMEOUT_MS)  # type: ignore[attr-defined]
    pg.locator("#summary-table tbody tr").nth(7).wait_for(timeout=TIMEOUT_MS)  # type: ignore[attr-defined]

    # The plots rendered with data: 8 markers (+ the 100 mm line) over 201 frames.
    errors_plot = pg.locator("#errors-plot")  # type: ignore[attr-defined]
    assert errors_plot.get_attribute("data-series") == "10"  # + the 100 mm line and the PCRB
    assert errors_plot.get_attribute("data-points") == "201"
    assert errors_plot.locator("canvas").count() == 1
    assert pg.locator("#ess-plot").get_attribute("data-series") == "8"  # type: ignore[attr-defined]
    chrono = pg.locator("#chronogram-canvas")  # type: ignore[attr-defined]
    assert int(chrono.get_attribute("data-cells")) >= 8 * 201
    assert _painted_pixels(pg, "#chronogram-canvas") > 5000
    assert _painted_pixels(pg, "#errors-plot canvas") > 2000
    rows = pg.locator("#summary-table tbody tr")  # type: ignore[attr-defined]
    assert rows.count() == 8 and "%" in rows.nth(0).inner_text()

    # The scene with the particle cloud sample of frame 0, then moved to frame 100.
    scene = pg.locator("#scene-canvas")  # type: ignore[attr-defined]
    pg.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelector('#scene-canvas').dataset.cloudFrame === '0'", timeout=TIMEOUT_MS
    )
    assert int(scene.get_attribute("data-particles")) > 0
    before = _painted_pixels(pg, "#scene-canvas")
    slider = pg.locator("#frame-slider")  # type: ignore[attr-defined]
    slider.fill("100")
    pg.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelector('#scene-canvas').dataset.cloudFrame === '100'", timeout=TIMEOUT_MS
    )
    assert scene.get_attribute("data-frame") == "100"
    assert pg.locator("#frame-label").inner_text() == "100"  # type: ignore[attr-defined]
    assert _painted_pixels(pg, "#scene-canvas") > 1000 and before > 1000
    pg.screenshot(path=str(ARTIFACTS / "job.png"), full_page=True)  # type: ignore[attr-defined]

    # Download the error series as CSV: every frame and marker is there.
    with pg.expect_download() as download_info:  # type: ignore[attr-defined]
        pg.get_by_text("errors (CSV)").click()  # type: ignore[attr-defined]
    saved = tmp_path / "errors.csv"
    download_info.value.save_as(saved)
    table = list(csv.DictReader(io.StringIO(saved.read_text())))
    assert len(table) == 201 * 8 and {"frame", "marker", "error_mm"} <= set(table[0])

    # The figure links serve PNGs.
    for name, (width_in, height_in) in {"scene": (7.5, 6.5), "errors": (8.0, 4.5)}.items():
        png = httpx.get(f"{service}/jobs/{job_id}/figures/{name}.png", timeout=60)
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        image = imread(io.BytesIO(png.content), format="png")  # report size at DPI
        assert image.shape[1] >= 0.8 * width_in * DPI and image.shape[0] >= 0.8 * height_in * DPI
    svg = httpx.get(f"{service}/jobs/{job_id}/figures/chronogram.svg", timeout=60)
    assert svg.headers["content-type"].startswith("image/svg+xml") and b"<svg" in svg.content

    # The jobs list shows it, succeeded.
    pg.goto(f"{service}/#/")  # type: ignore[attr-defined]
    row = pg.locator(f"#jobs-table tr[data-job-id='{job_id}']")  # type: ignore[attr-defined]
    row.wait_for(timeout=TIMEOUT_MS)
    assert "succeeded" in row.inner_text() and "e2e seed-cube" in row.inner_text()
    pg.screenshot(path=str(ARTIFACTS / "jobs.png"))  # type: ignore[attr-defined]


def test_study_batch_page_draws_the_curve(service: str, page: object) -> None:
    pg = page
    body = {
        "name": "particles study",
        "base": {"scene": {"preset": "seed-cube", "frames": 40}, "filter": {"particles": 100}},
        "sweep": {"filter.particles": [100, 1000, 10000]},
        "repeats": 2,
    }
    batch = httpx.post(f"{service}/batches", json=body, timeout=30).json()
    pg.goto(f"{service}/#/batches/{batch['id']}")  # type: ignore[attr-defined]
    # The table and the curve appear with the first finished jobs and update until all six.
    pg.locator("#batch-table tbody tr").nth(2).wait_for(timeout=TIMEOUT_MS)  # type: ignore[attr-defined]
    counts = pg.locator(".counts")  # type: ignore[attr-defined]
    wait_for(lambda: "6 succeeded" in counts.inner_text(), timeout_s=90)
    plot = pg.locator("#study-plot")  # type: ignore[attr-defined]
    # max, min (the band), the mean over markers, 8 markers, the thesis' table 3
    wait_for(lambda: plot.get_attribute("data-series") == str(3 + 8 + 1), timeout_s=30)
    assert plot.get_attribute("data-points") == "3"
    assert plot.get_attribute("data-markers") == "8" and plot.get_attribute("data-band") == "true"
    assert plot.get_attribute("data-xlog") == "true"  # 100 .. 10000 particles span decades
    assert plot.get_attribute("data-reference") == "table 3"
    assert plot.get_attribute("data-reference-points") == "3"
    assert "thesis table 3" in plot.inner_text()  # in the legend, marked as the thesis'
    assert "thesis" in pg.locator(".thesis-note").inner_text()  # type: ignore[attr-defined]
    assert "2/2" in pg.locator("#batch-table tbody tr").nth(0).inner_text()  # type: ignore[attr-defined]
    assert pg.locator(".cancel-batch").is_hidden()  # type: ignore[attr-defined]  # all done
    pg.screenshot(path=str(ARTIFACTS / "batch.png"), full_page=True)  # type: ignore[attr-defined]
    pg.locator("#study-metric").select_option("runtime")  # type: ignore[attr-defined]
    assert plot.get_attribute("data-series") == "2"  # run time and the thesis' table 4
    assert plot.get_attribute("data-reference") == "table 4"
    pg.locator("#study-metric").select_option("p100")  # type: ignore[attr-defined]
    assert plot.get_attribute("data-reference") == ""  # table 3 gives no P(<= 100 mm)
    assert plot.get_attribute("data-series") == str(3 + 8)
    figure = httpx.get(f"{service}/batches/{batch['id']}/figures/study.svg", timeout=60)
    assert figure.status_code == 200 and b"<svg" in figure.content
    assert b"thesis table 3" in figure.content and b"mean over markers" in figure.content


def test_noise_study_from_the_form_against_the_thesis_table_2(service: str, page: object) -> None:
    pg: Any = page
    pg.goto(f"{service}/#/new")
    form = pg.locator("#study-form")
    form.locator("[name=study]").select_option("noise")
    form.locator("[name=particles]").fill("100")
    form.locator("[name=repeats]").fill("1")
    form.locator("button[type=submit]").click()
    pg.wait_for_url("**/#/batches/*", timeout=TIMEOUT_MS)
    batch_id = int(pg.url.rsplit("/", 1)[1])
    batch = httpx.get(f"{service}/batches/{batch_id}", timeout=30).json()
    assert batch["sweep"] == STUDIES["noise"].as_sweep().sweep  # the engine's study, not a copy
    assert batch["repeats"] == 1 and batch["name"] == "study noise (bootstrap)"
    counts = pg.locator(".counts")
    wait_for(lambda: "4 succeeded" in counts.inner_text(), timeout_s=120)
    plot = pg.locator("#study-plot")
    wait_for(lambda: plot.get_attribute("data-reference-points") == "4", timeout_s=30)
    assert plot.get_attribute("data-reference") == "table 2"
    assert plot.get_attribute("data-xlog") == "false"  # pi/90 .. pi/900: one decade
    first_cells = pg.locator("#batch-table tbody tr").all_inner_texts()
    assert any(row.startswith("pi/90 (0.0349 rad)") for row in first_cells)
    pg.locator("#study-metric").select_option("p100")
    assert plot.get_attribute("data-reference") == "table 2"  # the thesis gives P there too
    pg.screenshot(path=str(ARTIFACTS / "batch-noise.png"), full_page=True)
