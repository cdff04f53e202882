"""What the browser tests share: where Chromium and the screenshots are, an offline page."""

from __future__ import annotations

import shutil
from typing import Any
from urllib.parse import urlsplit

import httpx

from tests.service.fixtures import REPO, wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = REPO / "artifacts" / "dashboard"


def finished_job(url: str, body: dict[str, Any]) -> int:
    """POST ``body`` as a job (202 asserted), wait for it to end; its id (it succeeded)."""
    answer = httpx.post(f"{url}/jobs", json=body, timeout=30)
    assert answer.status_code == 202, answer.text
    job_id = int(answer.json()["id"])
    wait_for(lambda: httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()["status"]
             in {"succeeded", "failed"}, timeout_s=180)
    assert httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()["status"] == "succeeded"
    return job_id


def run_rows(page: Any) -> dict[str, str]:
    """The job page's run table: field (its row's data-field) -> the shown value."""
    rows = page.locator(".run-table tbody tr")
    return {rows.nth(i).get_attribute("data-field"): rows.nth(i).locator("td").nth(1).inner_text()
            for i in range(rows.count())}
LOCAL_HOSTS = {"127.0.0.1", "localhost"}


class OfflinePage:
    """A page whose every request off localhost is aborted (and recorded), as on a lab
    network without Internet access."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.blocked: list[str] = []
        page.route("**/*", self._route)

    def _route(self, route: Any) -> None:
        url = route.request.url
        if urlsplit(url).scheme in {"http", "https"} and urlsplit(url).hostname not in LOCAL_HOSTS:
            self.blocked.append(url)
            route.abort()
        else:
            route.continue_()
