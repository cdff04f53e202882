"""Item 18 of issue 11 on the batch page: one button cancels the whole batch."""

from __future__ import annotations

from typing import Any

import httpx

from tests.dashboard.browser import ARTIFACTS
from tests.service.fixtures import Backend, Processes, long_job, wait_for

TIMEOUT_MS = 90_000


def test_cancel_batch_button_cancels_queued_and_running_jobs(
    sqlite_backend: Backend, procs: Processes, page: Any
) -> None:
    url = procs.server(sqlite_backend)
    procs.worker(sqlite_backend)
    body = {"name": "to cancel", "base": long_job(frames=4000),
            "sweep": {"filter.particles": [1000, 1001, 1002]}, "repeats": 2}
    batch = httpx.post(f"{url}/batches", json=body, timeout=30).json()
    jobs_url = f"{url}/jobs?batch={batch['id']}&limit=50"

    def statuses() -> list[str]:
        return [j["status"] for j in httpx.get(jobs_url, timeout=30).json()["items"]]

    wait_for(lambda: "running" in statuses(), timeout_s=60)
    page.goto(f"{url}/#/batches/{batch['id']}")
    button = page.locator(".cancel-batch")
    button.wait_for(state="visible", timeout=TIMEOUT_MS)
    page.screenshot(path=str(ARTIFACTS / "batch-cancel.png"))
    button.click()
    # Queued jobs are cancelled at once, the running one at its next frame: all six end
    # cancelled (none had finished: each runs for seconds), and the page says so.
    wait_for(lambda: statuses() == ["cancelled"] * 6, timeout_s=60)
    counts = page.locator(".counts")
    wait_for(lambda: "6 cancelled" in counts.inner_text(), timeout_s=30)
    assert button.is_hidden()  # the batch is done: nothing left to cancel
    assert page.locator(".cancel-result").inner_text() != ""
