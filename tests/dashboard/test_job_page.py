"""Items 17 and 19 of issue 11 on the job page: what was run, smoothed results next to the
filtered ones with the PCRB, both 2-camera checks, and the submit form's defaults."""

from __future__ import annotations

import math
from typing import Any

import httpx
import pytest

from tests.dashboard.browser import ARTIFACTS, finished_job, run_rows
from tests.service.fixtures import wait_for

TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service




def test_job_page_says_what_ran_and_shows_the_smoother_and_the_bound(
    service: str, page: Any
) -> None:
    body = {
        "scene": {"preset": "seed-cube", "frames": 60, "noise_std_rad": math.pi / 540},
        "filter": {"method": "bootstrap", "particles": 300, "resampling": "systematic",
                   "smoother": "ffbsi", "smoother_trajectories": 30},
        "seed": 3,
    }
    job_id = finished_job(service, body)
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    page.goto(f"{service}/#/jobs/{job_id}")
    page.locator("#summary-table tbody tr").nth(7).wait_for(timeout=TIMEOUT_MS)

    run = run_rows(page)
    assert run["method"] == "bootstrap" and run["particles"] == "300"
    assert run["resampling"] == "systematic" and run["seed"] == "3"
    assert run["motion model"].startswith("random_walk")
    assert run["smoother"] == "ffbsi (30 trajectories)"
    assert run["noise"] == "pi/540 (0.00582 rad)"

    headers = page.locator("#summary-table thead th").all_inner_texts()
    assert "ERM smoothed (mm)" in headers and "P(≤100 mm) smoothed" in headers
    assert "PCRB (mm)" in headers and [h for h in headers if h.startswith("P(")] == [
        "P(≤100 mm)", "P(≤100 mm) smoothed"]  # a planar run: radii_mm [100]
    first = dict(zip(headers, page.locator("#summary-table tbody tr").nth(0)
                     .locator("td").all_inner_texts(), strict=True))
    marker = result["markers"][0]
    assert first["ERM (mm)"] == f"{marker['mean_error_mm']:.1f}"
    assert first["ERM smoothed (mm)"] == f"{marker['smoothed']['mean_error_mm']:.1f}"
    assert first["P(≤100 mm) smoothed"] == f"{100 * marker['smoothed']['p_within_100mm']:.1f} %"
    assert first["PCRB (mm)"] == f"{marker['pcrb_rmse_mm']:.1f}"

    # Error plot: filtered lines, the 100 mm line and the PCRB; the smoothed curves on demand.
    plot = page.locator("#errors-plot")
    assert plot.get_attribute("data-pcrb") == "true"
    assert plot.get_attribute("data-smoothed") == "false"
    assert plot.get_attribute("data-series") == str(8 + 1 + 1)
    page.check("#show-smoothed")
    assert plot.get_attribute("data-smoothed") == "true"
    assert plot.get_attribute("data-series") == str(8 + 1 + 1 + 8 + 1)  # + smoothing PCRB
    page.uncheck("#show-pcrb")
    assert plot.get_attribute("data-series") == str(8 + 1 + 8 + 1)
    page.check("#show-pcrb")
    assert "reference curve" in page.locator(".pcrb-note").inner_text()
    page.screenshot(path=str(ARTIFACTS / "job-smoothed.png"), full_page=True)


def test_co_located_cameras_pass_the_count_check_but_not_the_geometric_one(
    service: str, page: Any
) -> None:
    body = {
        "scene": {
            "cameras": [{"position_m": [0.0, 15.0]} for _ in range(3)],
            "body": {"kind": "cube"}, "motion": {"kind": "reference"}, "frames": 40,
        },
        "filter": {"particles": 200},
        "seed": 1,
    }
    job_id = finished_job(service, body)
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    assert result["hypothesis_holds"] and not result["observable_holds"]
    page.goto(f"{service}/#/jobs/{job_id}")
    page.locator("#summary-table tbody tr").nth(7).wait_for(timeout=TIMEOUT_MS)
    assert "holds in every frame" in page.locator(".hypothesis").inner_text()
    geometric = page.locator(".observability").inner_text()
    assert "undetermined in 40 frames (0–39)" in geometric and "5°" in geometric
    chrono = page.locator("#chronogram-canvas")
    assert chrono.get_attribute("data-broken") == "0"
    assert chrono.get_attribute("data-unobservable-frames") == "40"
    assert chrono.get_attribute("data-unobservable-cells") == str(40 * 8)
    headers = page.locator("#summary-table thead th").all_inner_texts()
    assert "unobservable frames" in headers and "ERM smoothed (mm)" not in headers
    assert page.locator("#errors-plot").get_attribute("data-smoothed") == "none"
    page.screenshot(path=str(ARTIFACTS / "job-co-located.png"), full_page=True)


def test_submit_form_defaults_to_the_thesis_scene_and_reads_pi_fractions(
    service: str, page: Any
) -> None:
    page.goto(f"{service}/#/new")
    form = page.locator("#job-form")
    preset = form.locator("[name=preset]")
    wait_for(lambda: preset.input_value() == "seed-cube", timeout_s=30)
    noise = form.locator("[name=noise_std_rad]")
    assert noise.input_value() == "pi/180"
    assert form.locator(".noise-value").inner_text() == "= pi/180 (0.0175 rad)"

    noise.fill("pi/0")
    form.locator("button[type=submit]").click()
    error = form.locator(".error")
    wait_for(lambda: "scene.noise_std_rad" in error.inner_text(), timeout_s=30)
    assert "pi/180" in error.inner_text() and "#/new" in page.url

    noise.fill("2pi/1080")
    assert form.locator(".noise-value").inner_text() == "= pi/540 (0.00582 rad)"
    form.locator("[name=particles]").fill("200")
    form.locator("button[type=submit]").click()
    page.wait_for_url("**/#/jobs/*", timeout=TIMEOUT_MS)
    job_id = int(page.url.rsplit("/", 1)[1])
    spec = httpx.get(f"{service}/jobs/{job_id}", timeout=30).json()["spec"]
    assert spec["scene"]["noise_std_rad"] == pytest.approx(math.pi / 540, rel=1e-15)
    assert len(spec["scene"]["cameras"]) == 5 and len(spec["scene"]["obstacles"]) == 3
    page.locator(".run-table tbody tr").first.wait_for(timeout=TIMEOUT_MS)
    assert run_rows(page)["noise"] == "pi/540 (0.00582 rad)"
