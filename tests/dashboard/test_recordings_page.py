"""The recordings page (issue 14): upload Eb015pi.c3d in Chromium, its gaps chronogram, a smoother
repair run by the real worker, a marker's filled segment with its band, and the repaired C3D
downloaded and read back (its filled samples marked as the job's result says)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from engine.formats import read_markers
from tests.dashboard.browser import ARTIFACTS

TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service


def test_upload_repair_and_download_a_capture(
    service: str, page: Any, shared_dir: Path, tmp_path: Path
) -> None:
    capture = shared_dir / "realdata" / "Eb015pi.c3d"
    if not capture.is_file():
        pytest.skip(f"no {capture}")
    page.goto(f"{service}/#/recordings")
    page.set_input_files("#upload-form [name=file]", str(capture))
    page.click("#upload-form button[type=submit]")
    page.wait_for_url("**/#/recordings/*", timeout=TIMEOUT_MS)
    recording_id = int(page.url.rsplit("/", 1)[1])
    recording = httpx.get(f"{service}/recordings/{recording_id}", timeout=30).json()
    assert recording["name"] == "Eb015pi.c3d"
    canvas = page.locator("#gaps-canvas")
    page.wait_for_function("document.querySelector('#gaps-canvas').dataset.missing !== undefined",
                           timeout=TIMEOUT_MS)
    missing = sum(gap["length"] for gap in recording["gaps"])
    assert int(canvas.get_attribute("data-missing")) == missing > 0
    assert canvas.get_attribute("data-filled") == "0"
    assert "26 markers, 450 frames at 50 Hz" in page.locator(".recording-info").inner_text()

    page.select_option("#repair-form [name=method]", "smoother")
    page.fill("#repair-form [name=max_gap_frames]", "10")  # the short gaps: a fast test
    page.click("#repair-form button[type=submit]")
    page.wait_for_url("**/repairs/*", timeout=TIMEOUT_MS)
    job_id = int(page.url.rsplit("/", 1)[1])
    page.locator(".repair-result").wait_for(state="visible", timeout=TIMEOUT_MS)
    summary = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    assert summary["kind"] == "repair" and summary["recording_id"] == recording_id
    assert summary["filled"] > 0
    assert int(canvas.get_attribute("data-filled")) == summary["filled"]
    assert f"filled {summary['filled']} of {missing}" in page.locator(".repair-totals").inner_text()

    plot = page.locator("#repair-plot")
    label = page.locator("#repair-marker option:checked").inner_text()
    marker = next(m for m in summary["markers"] if m["label"] == label)
    assert int(plot.get_attribute("data-filled")) == marker["filled"] > 0
    assert plot.get_attribute("data-band") == str(marker["filled"])  # a std at every fill
    assert int(plot.get_attribute("data-measured")) == 450 - marker["missing"]
    assert page.locator("#repair-plot canvas").count() >= 1
    page.screenshot(path=str(ARTIFACTS / "recording-repair.png"), full_page=True)
    links = page.locator(".repair-list a")  # the recording's repair jobs, as it was loaded
    assert links.count() == 1 and links.inner_text().startswith(f"job {job_id} (")
    assert links.get_attribute("href") == f"#/recordings/{recording_id}/repairs/{job_id}"

    # the job's own page is its recording's page
    page.goto(f"{service}/#/jobs/{job_id}")
    page.wait_for_url(f"**/#/recordings/{recording_id}/repairs/{job_id}", timeout=TIMEOUT_MS)
    page.locator(".repair-downloads .download-c3d").wait_for(timeout=TIMEOUT_MS)
    with page.expect_download(timeout=TIMEOUT_MS) as info:
        page.click(".repair-downloads .download-c3d")
    download = info.value
    assert download.suggested_filename == f"job-{job_id}-repaired.c3d"
    saved = tmp_path / "repaired.c3d"
    download.save_as(str(saved))
    repaired = read_markers(saved)
    original = read_markers(capture)
    assert repaired.filled is not None and int(repaired.filled.sum()) == summary["filled"]
    assert repaired.labels == original.labels
    np.testing.assert_array_equal(repaired.filled & original.missing, repaired.filled)
    measured = ~original.missing
    np.testing.assert_allclose(repaired.positions_m[measured], original.positions_m[measured],
                               atol=1e-6)

    # deleted, the recording's repair is still shown (from the job's result)
    assert httpx.delete(f"{service}/recordings/{recording_id}", timeout=30).status_code == 204
    page.reload()
    page.locator(".repair-result").wait_for(state="visible", timeout=TIMEOUT_MS)
    assert f"no recording {recording_id}" in page.locator(".recording-info").inner_text()
    assert page.locator(".repair-downloads a").count() == 3
