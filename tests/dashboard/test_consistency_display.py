"""Issue 15 on the job page: the filter's consistency test is shown (the summary line and the
chronogram's third tick row), for a lost filter and for a consistent one."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from engine.robustness import robustness_scenes
from tests.dashboard.browser import ARTIFACTS, finished_job

TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service



def _show(page: Any, url: str, job_id: int) -> tuple[str, Any]:
    page.goto(f"{url}/#/jobs/{job_id}")
    page.locator("#summary-table tbody tr").first.wait_for(timeout=TIMEOUT_MS)
    line = page.locator(".consistency")
    line.wait_for(timeout=TIMEOUT_MS)
    return line.inner_text(), line


def test_a_lost_filter_is_shown_inconsistent_on_the_job_page(service: str, page: Any) -> None:
    """A 14 rad/s spin and the fixed-noise rigid filter (it loses the body, README issue 15):
    the summary names the frame count the result holds, and the chronogram ticks them."""
    drawn = robustness_scenes(2, 1)[1]
    body = {
        "scene": {**drawn.scene, "frames": 120,
                  "motion": {"kind": "explicit",
                             "positions_m": drawn.truth_m[:120].tolist()}},
        "filter": {"method": "rigid", "rigid_noise": "fixed", "particles": 300},
        "seed": 0,
    }
    job_id = finished_job(service, body)
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    count = result["inconsistent_frame_count"]
    assert count > 20  # the scene does lose the fixed filter
    text, line = _show(page, service, job_id)
    assert f"filter inconsistent in {count} frames" in text
    assert "motion faster than the model?" in text
    assert "broken" in (line.get_attribute("class") or "")
    chrono = page.locator("#chronogram-canvas")
    assert chrono.get_attribute("data-inconsistent-frames") == str(count)
    page.screenshot(path=str(ARTIFACTS / "job-inconsistent.png"), full_page=True)


def test_a_consistent_filter_says_so(service: str, page: Any) -> None:
    body = {"scene": {"preset": "seed-cube", "frames": 40},
            "filter": {"method": "rigid", "particles": 300}, "seed": 1}
    job_id = finished_job(service, body)
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    assert result["inconsistent_frame_count"] == 0
    text, line = _show(page, service, job_id)
    assert "consistent in every frame" in text
    assert "broken" not in (line.get_attribute("class") or "")
    assert page.locator("#chronogram-canvas").get_attribute("data-inconsistent-frames") == "0"
