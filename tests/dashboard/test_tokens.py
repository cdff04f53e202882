"""Item 14 of issue 11: the dashboard on a server that needs tokens for reads and writes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx

from tests.dashboard.browser import ARTIFACTS
from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for

TIMEOUT_MS = 90_000
WRITE_TOKEN = "write-secret-1"
READ_TOKEN = "read-secret-2"


def test_token_field_unlocks_the_jobs_list_and_submission(
    sqlite_backend: Backend, procs: Processes, page: Any
) -> None:
    sqlite_backend.reset()
    url = procs.server(sqlite_backend, MOCAP_API_TOKEN=WRITE_TOKEN, MOCAP_READ_TOKEN=READ_TOKEN)
    procs.worker(sqlite_backend)
    job = httpx.post(f"{url}/jobs", json={**TINY_JOB, "name": "made by curl"},
                     headers={"Authorization": f"Bearer {WRITE_TOKEN}"}, timeout=30).json()

    # Without a token: the list is not silently empty, a message asks for the token.
    page.goto(f"{url}/#/")
    message = page.locator("#auth-message")
    message.wait_for(state="visible", timeout=TIMEOUT_MS)
    assert "token" in message.inner_text().lower()
    assert "MOCAP_READ_TOKEN" in message.inner_text()
    assert page.locator("#jobs-table tbody tr").count() == 0
    page.screenshot(path=str(ARTIFACTS / "token-needed.png"))

    # The read token shows the list (and is kept across a reload, in localStorage).
    page.fill("#token-form [name=token]", READ_TOKEN)
    page.click("#token-form button[type=submit]")
    row = page.locator(f"#jobs-table tr[data-job-id='{job['id']}']")
    row.wait_for(timeout=TIMEOUT_MS)
    assert "made by curl" in row.inner_text() and message.is_hidden()
    page.reload()
    row.wait_for(timeout=TIMEOUT_MS)
    assert page.evaluate("localStorage.getItem('mocap-pf.token')") == READ_TOKEN

    # The read token cannot submit: the message names the write token.
    page.goto(f"{url}/#/new")
    form = page.locator("#job-form")
    form.locator("[name=particles]").fill("200")
    form.locator("button[type=submit]").click()
    wait_for(lambda: "MOCAP_API_TOKEN" in message.inner_text(), timeout_s=30)
    assert message.is_visible()

    # With the write token the submission goes through and the job page follows it.
    page.fill("#token-form [name=token]", WRITE_TOKEN)
    page.click("#token-form button[type=submit]")
    form = page.locator("#job-form")
    form.locator("[name=particles]").fill("200")
    form.locator("[name=name]").fill("made in the browser")
    form.locator("button[type=submit]").click()
    page.wait_for_url("**/#/jobs/*", timeout=TIMEOUT_MS)
    page.locator(".status.succeeded").wait_for(timeout=TIMEOUT_MS)
    page.locator("#summary-table tbody tr").first.wait_for(timeout=TIMEOUT_MS)
    assert message.is_hidden()
    new_id = int(page.url.rsplit("/", 1)[1])
    stored = httpx.get(f"{url}/jobs/{new_id}",
                       headers={"Authorization": f"Bearer {READ_TOKEN}"}, timeout=30).json()
    assert stored["name"] == "made in the browser" and stored["status"] == "succeeded"

    # Downloads carry the token too.
    with page.expect_download() as download_info:
        page.get_by_text("errors (CSV)").click()
    assert download_info.value.suggested_filename == f"job-{new_id}-errors.csv"
    assert Path(download_info.value.path()).read_text().startswith("frame,marker,error_mm")
    page.screenshot(path=str(ARTIFACTS / "token-job.png"), full_page=True)
